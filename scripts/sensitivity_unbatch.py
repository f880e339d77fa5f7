"""Snakemake entry point of rule sensitivity_cell when cells run in batches (sensitivity.cells_per_job > 1):
the cell's record copied from its batch's folder (rule sensitivity_batch)."""

import logging
import sys
from pathlib import Path

sys.path.insert(0, str(Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from refpose import io
from refpose.smk import rule_log

with rule_log(snakemake):
    cell = snakemake.wildcards.cell
    logging.getLogger("refpose.sensitivity").info(
        f"{cell}: run in {snakemake.input.batch} (rule sensitivity_batch; its log under logs/)"
    )
    io.copy_file(Path(snakemake.input.batch) / f"{cell}.json", snakemake.output[0])
