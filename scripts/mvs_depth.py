"""Snakemake entry point of rule mvs_depth (see refpose.mvs.pipeline.run_depth)."""

import sys

sys.path.insert(0, str(__import__('pathlib').Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from pathlib import Path

from refpose import io
from refpose.mvs.pipeline import run_depth
from refpose.smk import rule_log

with rule_log(snakemake):
    images = Path(snakemake.params.images)
    report = run_depth(
        Path(snakemake.input.extended),
        images,
        Path(snakemake.output.work),
        snakemake.params.conf,
        threads=snakemake.threads,
    )
    io.write_json(snakemake.output.report, report)
