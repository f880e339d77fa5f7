"""Snakemake entry point of rule gt_sfm (see refpose.gt.sfm)."""

import logging
import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)


import pycolmap

from refpose import io
from refpose.gt.sfm import evaluate
from refpose.smk import read_input, rule_log

log = logging.getLogger("refpose.gt")

with rule_log(snakemake):
    inp = snakemake.input
    names = lambda k: read_input(snakemake, k, io.read_image_list, [])  # noqa: E731
    rep = evaluate(
        io.read_poses(inp.gt_poses),
        pycolmap.Reconstruction(inp.extended),
        io.read_poses(inp.initial),
        db=names("db"),
        extra=names("extra"),
        sequences=names("sequences"),
        queries=list(io.read_camera_records(inp.queries)),
        info=read_input(snakemake, "images", io.read_json),
    )
    for k, v in rep.items():
        if not isinstance(v, dict):
            log.info(f"{k}: {v}")
    io.write_json(snakemake.output[0], rep)
