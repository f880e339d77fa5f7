"""Snakemake entry point of rule mvs_mesh (see refpose.mvs.pipeline.run_mesh)."""

import sys

sys.path.insert(0, str(__import__('pathlib').Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from pathlib import Path

from refpose import io
from refpose.mvs.pipeline import run_mesh
from refpose.reproducible import colmap_threads
from refpose.smk import rule_log

with rule_log(snakemake):
    stats = run_mesh(
        Path(snakemake.input.fused),
        Path(snakemake.output.mesh),
        snakemake.params.conf,
        [Path(p) for p in snakemake.input.reports],
        threads=colmap_threads(snakemake.threads, snakemake.params.reproducible),
    )
    io.write_json(snakemake.output.stats, stats)
