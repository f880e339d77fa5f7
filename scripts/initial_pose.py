"""Snakemake entry point of rule initial_pose: one night query's initial pose (see refpose.initial)."""

import logging
import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)


import pycolmap

from refpose import io
from refpose.initial import initial_pose, query_spec
from refpose.smk import read_input, rule_log

log = logging.getLogger("refpose.initial")

with rule_log(snakemake):
    inp, p = snakemake.input, snakemake.params
    spec = p.spec
    if spec is None:  # a synthetic dataset: the query's lines from the generated lists
        spec = query_spec(
            p.name,
            io.read_camera_records(inp.queries),
            read_input(snakemake, "pairs", io.read_pairs, []),
            read_input(snakemake, "initial", io.read_poses, {}),
        )
    localized = read_input(snakemake, "localized", io.read_json)
    rec = initial_pose(spec, pycolmap.Reconstruction(inp.extended), localized, p.prefer)
    log.info(f"{p.name}: {rec['status']}: {rec['reason']}")
    io.write_json(snakemake.output[0], rec)
