"""Snakemake entry point of rule sfm_reference (see refpose.sfm.reference)."""
import sys

sys.path.insert(0, str(__import__('pathlib').Path(snakemake.scriptdir).parent))  # noqa: F821  refpose without installing it (conda envs)

from pathlib import Path

from refpose.sfm.reference import write_reference
from refpose.smk import rule_log

with rule_log(snakemake):  # noqa: F821
    root = Path(snakemake.input.images).parent  # noqa: F821
    write_reference(root, Path(snakemake.input.base), Path(snakemake.input.extended),  # noqa: F821
                    Path(snakemake.output.model), Path(snakemake.output.stats))  # noqa: F821
