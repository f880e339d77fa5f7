"""Snakemake entry point of rules baseline_sift and baseline_learned: one night query registered directly
against the model (see refpose.baselines.register.run_query). A query that cannot be registered is a
record with status failed and the reason, never an error."""

import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from pathlib import Path

import torch

from refpose import io
from refpose.baselines import BaselineConf, acceptance
from refpose.baselines.register import run_query
from refpose.sfm.base import read_model
from refpose.smk import rule_log

with rule_log(snakemake):
    torch.set_num_threads(snakemake.threads)
    inp, p = snakemake.input, snakemake.params
    conf = BaselineConf.from_conf(p.conf)
    if snakemake.wildcards.method == "sift":
        from refpose.baselines.sift import SiftSource

        source = SiftSource(Path(inp.model), Path(inp.database), conf, p.sfm, snakemake.threads)
        selection = source.rec
    else:
        from refpose.baselines.learned import LearnedSource

        source = LearnedSource(Path(inp.learned), Path(inp.features), conf, p.d2net_weights)
        selection = read_model(Path(inp.model))  # the images are chosen in the SIFT model, the same for both
    record = run_query(source, io.read_json(inp.initial), Path(p.images), selection, conf, acceptance(p.refine))
    io.write_json(snakemake.output[0], record)
