"""Snakemake entry point of rule gt_mesh (see refpose.gt.mesh)."""

import logging
import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from pathlib import Path

from refpose import io
from refpose.gt.mesh import evaluate
from refpose.smk import read_input, rule_log

log = logging.getLogger("refpose.gt")

with rule_log(snakemake):
    inp = snakemake.input
    rep = evaluate(
        Path(inp.gt_mesh),
        Path(inp.mesh),
        read_input(snakemake, "db_intrinsics", io.read_cameras, {}),
        io.read_poses(inp.gt_poses),
        io.read_image_list(inp.db),
        surface_classes=read_input(snakemake, "surface_classes", Path),
    )
    for k, v in rep.items():
        log.info(f"{k}: {v}")
    io.write_json(snakemake.output[0], rep)
