"""Snakemake entry point of rule mvs_fuse (see refpose.mvs.pipeline.run_fusion)."""

import sys

sys.path.insert(0, str(__import__('pathlib').Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from pathlib import Path

from refpose import io
from refpose.mvs.pipeline import run_fusion
from refpose.smk import rule_log

with rule_log(snakemake):
    report = run_fusion(
        Path(snakemake.input.work),
        Path(snakemake.output.fused),
        snakemake.params.conf,
        threads=snakemake.threads,
    )
    io.write_json(snakemake.output.report, report)
