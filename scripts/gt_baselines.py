"""Snakemake entry point of rule gt_baselines (see refpose.gt.baselines)."""

import logging
import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from refpose import io
from refpose.gt.baselines import evaluate
from refpose.smk import rule_log

with rule_log(snakemake):
    inp = snakemake.input
    rep = evaluate(
        io.read_json(inp.refine_summary), {m: io.read_json(inp[m]) for m in ("sift", "learned")}, io.read_poses(inp.gt_poses)
    )
    log = logging.getLogger("refpose.gt")
    for m, r in rep["methods"].items():
        log.info(f"{m}: " + ", ".join(f"{k} {v}" for k, v in r.items() if not isinstance(v, dict)))
    log.info(f"refined beats: {rep['refined_beats']}")
    io.write_json(snakemake.output[0], rep)
