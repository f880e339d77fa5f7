"""Snakemake entry point of rule baseline_figure: one query's review sheet (see refpose.baselines.review)."""

import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

import torch

from refpose import io
from refpose.baselines.review import review_sheet
from refpose.smk import rule_log

with rule_log(snakemake):
    torch.set_num_threads(snakemake.threads)
    inp = snakemake.input
    sheet = review_sheet(
        snakemake.params.image,
        io.read_json(inp.initial),
        io.read_json(inp.refined),
        {m: io.read_json(inp[m]) for m in ("sift", "learned")},
        inp.mesh,
        snakemake.params.refine,
    )
    io.write_image(snakemake.output[0], sheet, quality=88)
