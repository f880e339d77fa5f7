"""Snakemake entry point of rule sensitivity_batch (sensitivity.cells_per_job > 1): several cells of one
query's grid, the mesh, the networks and the query's features loaded once, one record per cell in the
batch's folder (refpose.sensitivity.query_cells); rule sensitivity_cell copies them out."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

import torch

from refpose import io
from refpose.sensitivity import query_cells
from refpose.smk import rule_log

with rule_log(snakemake):
    torch.set_num_threads(snakemake.threads)
    records = query_cells(snakemake.input, snakemake.params, list(snakemake.params.cells), snakemake.threads)
    with io.atomic_dir(snakemake.output.batch) as tmp:  # all the cells or none
        for cell, rec in records.items():
            io.write_json(Path(tmp) / f"{cell}.json", rec)
