"""Snakemake entry point of rule refine_batch: a batch of night queries refined with one renderer and one
set of networks (see refpose.refine.run_batch); each query's outputs in the batch's folder."""

import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)


import torch

from refpose import io
from refpose.invsfm import job_renderer
from refpose.refine import RefineConf, run_batch
from refpose.smk import rule_log

with rule_log(snakemake):
    p = snakemake.params
    torch.set_num_threads(snakemake.threads)
    conf = RefineConf.from_conf({**p.refine, "num_threads": snakemake.threads})
    mesh = snakemake.input.get("tiles", snakemake.input.get("mesh"))
    queries = [{"wildcard": q, "initial": f, "image": i} for q, f, i in zip(p.queries, snakemake.input.initial, p.images)]
    with io.atomic_dir(snakemake.output.batch) as tmp:  # the folder appears whole, with every query's outputs
        run_batch(queries, mesh, conf, tmp, tiles=p.get("tiles"), invsfm=job_renderer(conf.views, snakemake.input, p.invsfm))
