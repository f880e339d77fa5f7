"""Snakemake entry point of rule baseline_model (see refpose.baselines.model)."""

import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from pathlib import Path

from refpose import io
from refpose.baselines.model import write_baseline_model
from refpose.smk import read_input, rule_log

with rule_log(snakemake):
    inp = snakemake.input
    stats = write_baseline_model(
        Path(inp.reference),
        Path(inp.extended),
        read_input(snakemake, "extra", io.read_image_list, []),
        Path(snakemake.output.model),
    )
    io.write_json(snakemake.output.stats, stats)
