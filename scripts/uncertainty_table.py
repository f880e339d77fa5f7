"""Snakemake entry point of rule uncertainty_table: the per-query uncertainty records as one table
(query × estimator × fraction) and the reported uncertainty of every query."""

import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from refpose import io
from refpose.smk import rule_log
from refpose.uncertainty import reported, table

with rule_log(snakemake):
    records = [io.read_json(p) for p in snakemake.input.records]
    t = table(records)
    with io.atomic_path(snakemake.output.table) as tmp:
        t.to_parquet(tmp, index=False)
    p = snakemake.params
    io.write_json(
        snakemake.output.summary,
        {
            "reported": {"estimate": p.reported, "multiple": p.multiple},
            "status": {r["query"]: r["status"] for r in records},
            "reported_uncertainty": reported(records, p.reported, p.multiple),
        },
    )
