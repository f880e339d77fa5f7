"""Snakemake entry point of rule invsfm_train (see refpose.invsfm.train.train_dataset)."""

import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

import torch

from refpose.invsfm import InvsfmConf
from refpose.invsfm.train import train_dataset
from refpose.smk import rule_log

with rule_log(snakemake):
    torch.set_num_threads(snakemake.threads)
    inp, out, p = snakemake.input, snakemake.output, snakemake.params
    train_dataset(
        inp.reference,
        inp.database,
        inp.mesh,
        p.images,
        out.weights,
        out.record,
        out.figure,
        InvsfmConf.from_conf(p.invsfm),
        renderer=p.renderer,
    )
