"""Snakemake entry point of rule sfm_reference (see refpose.sfm.reference)."""

import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from pathlib import Path

from refpose import io
from refpose.dataset import read_image_names
from refpose.sfm.reference import write_reference
from refpose.smk import read_input, rule_log

with rule_log(snakemake):
    inp = snakemake.input
    write_reference(
        Path(inp.base),
        Path(inp.extended),
        Path(snakemake.output.model),
        Path(snakemake.output.stats),
        db=read_input(snakemake, "db", read_image_names),
        extra=read_input(snakemake, "extra", io.read_image_list, []),
        sequences=read_input(snakemake, "sequences", io.read_image_list, []),
        # a report written before sfm.extend_base_poses: the extension held the base frames
        base_poses=io.read_json(inp.extended_report).get("base_poses", "fixed"),
    )
