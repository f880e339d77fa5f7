"""Snakemake entry point of rule baseline_differences: the refined poses against each baseline and the
initial poses (differences.parquet, a summary, the cumulative plot; see refpose.baselines.compare)."""

import logging
import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from refpose import io
from refpose.baselines import compare
from refpose.figures import cumulative_plot
from refpose.smk import rule_log

with rule_log(snakemake):
    inp, out = snakemake.input, snakemake.output
    baselines = {m: io.read_json(inp[m]) for m in ("sift", "learned")}
    table = compare.differences(io.read_json(inp.refine_summary), baselines)
    with io.atomic_path(out.table) as tmp:
        table.to_parquet(tmp, index=False)
    summary = compare.summary(table)
    for m, s in summary.items():
        if isinstance(s, dict):
            logging.getLogger("refpose.baselines").info(f"refined vs {m}: {s}")
    n = summary["n_accepted"]
    with io.atomic_path(out.figure) as tmp:
        cumulative_plot(
            compare.curves(table),
            tmp,
            f"{snakemake.wildcards.ds}: pose differences of the {n} accepted refined poses",
            thresholds=[(0.25, 2.0), (0.5, 5.0)],
        )
    io.write_json(out.summary, summary)
