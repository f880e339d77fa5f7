"""Snakemake entry point of rule sensitivity_cell: one query's starts in one cell of the grid of initial
pose errors, each refined (refpose.sensitivity.query_cells)."""

import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

import torch

from refpose import io
from refpose.sensitivity import query_cells
from refpose.smk import rule_log

with rule_log(snakemake):
    torch.set_num_threads(snakemake.threads)
    cell = snakemake.wildcards.cell
    io.write_json(snakemake.output[0], query_cells(snakemake.input, snakemake.params, [cell], snakemake.threads)[cell])
