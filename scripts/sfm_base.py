"""Snakemake entry point of rule sfm_base (see refpose.sfm.base)."""
import sys

sys.path.insert(0, str(__import__('pathlib').Path(snakemake.scriptdir).parent))  # noqa: F821  refpose without installing it (conda envs)

from pathlib import Path

from refpose import io
from refpose.sfm.base import build_base
from refpose.smk import rule_log

with rule_log(snakemake):  # noqa: F821
    root = Path(snakemake.input.images).parent  # noqa: F821
    report = build_base(root, Path(snakemake.output.model), Path(snakemake.params.work), snakemake.params.conf,  # noqa: F821
                        threads=snakemake.threads)  # noqa: F821
    io.write_json(snakemake.output.report, report)  # noqa: F821
