"""Snakemake entry point of rule baseline_query (one night query registered directly against the model)
and of rule baseline_batch (a batch's queries, refine.group_size > 1, with the model, the features and the
networks loaded once, into its folder as <query>.json); see refpose.baselines.register.run_query. A query
that cannot be registered is a record with status failed and the reason, never an error."""

import contextlib
import logging
import sys
from pathlib import Path

sys.path.insert(0, str(Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

import torch

from refpose import io
from refpose.baselines import BaselineConf, acceptance
from refpose.baselines.register import failed_record, run_query
from refpose.names import from_wildcard
from refpose.sfm.base import read_model
from refpose.smk import rule_log

log = logging.getLogger("refpose.baselines")

with rule_log(snakemake):
    torch.set_num_threads(snakemake.threads)
    inp, p, out = snakemake.input, snakemake.params, snakemake.output
    batch = "batch" in out.keys()
    conf = BaselineConf.from_conf(p.conf)
    if snakemake.wildcards.method == "sift":
        from refpose.baselines.sift import SiftSource

        source = SiftSource(Path(inp.model), Path(inp.database), conf, p.sfm, snakemake.threads)
        selection = source.rec
    else:
        from refpose.baselines.learned import LearnedSource

        source = LearnedSource(Path(inp.learned), Path(inp.features), conf, p.d2net_weights)
        selection = read_model(Path(inp.model))  # the images are chosen in the SIFT model, the same for both
    initials, accept = (list(inp.initial) if batch else [inp.initial]), acceptance(p.refine)
    with io.atomic_dir(out.batch) if batch else contextlib.nullcontext() as folder:
        outs = [Path(folder) / f"{q}.json" for q in p.queries] if batch else [out[0]]
        for i, (initial, out_file) in enumerate(zip(initials, outs, strict=True)):
            try:
                record = run_query(source, io.read_json(initial), Path(p.images), selection, conf, accept)
            except Exception as e:  # in a batch this query only
                if not batch:
                    raise
                log.warning(f"{initial}: the batch job raised ({type(e).__name__}: {e})", exc_info=True)
                why = f"error in the batch job: {type(e).__name__}: {e}"
                record = failed_record(source, from_wildcard(p.queries[i]), why)
            io.write_json(out_file, record)
            if batch:
                log.info(f"{record['query']}: {record['status']} ({i + 1}/{len(outs)})")
