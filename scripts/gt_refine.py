"""Snakemake entry point of rule gt_refine (see refpose.gt.refine)."""

import logging
import sys

sys.path.insert(0, str(__import__('pathlib').Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)


from refpose import io
from refpose.gt.refine import evaluate
from refpose.smk import rule_log

log = logging.getLogger("refpose.gt")

with rule_log(snakemake):
    summary = io.read_json(snakemake.input.summary)
    rep = evaluate(summary, io.read_poses(snakemake.input.poses), io.read_poses(snakemake.input.gt_poses))
    for k, v in rep.items():
        if not isinstance(v, dict):
            log.info(f"{k}: {v}")
    io.write_json(snakemake.output[0], rep)
