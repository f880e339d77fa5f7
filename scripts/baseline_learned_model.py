"""Snakemake entry point of rule baseline_learned_model: the baseline model re-triangulated with the
learned features (see refpose.baselines.learned.triangulate)."""

import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

import tempfile
from pathlib import Path

import torch

from refpose import io
from refpose.baselines import BaselineConf
from refpose.baselines.learned import triangulate
from refpose.reproducible import colmap_threads
from refpose.smk import rule_log

with rule_log(snakemake):
    torch.set_num_threads(snakemake.threads)
    out = snakemake.output
    with tempfile.TemporaryDirectory(prefix="refpose_triangulate_") as work:
        report = triangulate(
            Path(snakemake.input.model),
            Path(snakemake.params.images),
            Path(out.model),
            Path(out.features),
            Path(work),
            BaselineConf.from_conf(snakemake.params.conf),
            d2net_weights=snakemake.params.d2net_weights,
            threads=colmap_threads(snakemake.threads, snakemake.params.reproducible),
        )
    io.write_json(out.report, report)
