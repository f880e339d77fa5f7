"""Snakemake entry point of rule sfm_extend (see refpose.sfm.extend)."""
import sys

sys.path.insert(0, str(__import__('pathlib').Path(snakemake.scriptdir).parent))  # noqa: F821  refpose without installing it (conda envs)

from pathlib import Path

from refpose import io
from refpose.sfm.extend import extend
from refpose.smk import rule_log

with rule_log(snakemake):  # noqa: F821
    root = Path(snakemake.input.images).parent  # noqa: F821
    report = extend(root, Path(snakemake.input.base), Path(snakemake.params.base_db), Path(snakemake.output.model),  # noqa: F821
                    Path(snakemake.params.work), snakemake.params.conf, threads=snakemake.threads)  # noqa: F821
    io.write_json(snakemake.output.report, report)  # noqa: F821
