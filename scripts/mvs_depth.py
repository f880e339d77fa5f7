"""Snakemake entry point of rule mvs_depth (see refpose.mvs.pipeline.run_depth)."""
import sys

sys.path.insert(0, str(__import__('pathlib').Path(snakemake.scriptdir).parent))  # noqa: F821  refpose without installing it (conda envs)

from pathlib import Path

from refpose import io
from refpose.mvs.pipeline import run_depth
from refpose.smk import rule_log

with rule_log(snakemake):  # noqa: F821
    images = Path(snakemake.params.images)  # noqa: F821
    report = run_depth(Path(snakemake.input.extended), images, Path(snakemake.output.work), snakemake.params.conf,  # noqa: F821
                       threads=snakemake.threads)  # noqa: F821
    io.write_json(snakemake.output.report, report)  # noqa: F821
