"""Snakemake entry point of rule refine_query (and refine_compare): one night query (see
refpose.refine.query_job)."""

import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)


import torch

from refpose import io
from refpose.invsfm import job_renderer
from refpose.refine import RefineConf, query_job, write_query_outputs
from refpose.smk import rule_log

with rule_log(snakemake):
    p, out = snakemake.params, snakemake.output
    torch.set_num_threads(snakemake.threads)
    conf = RefineConf.from_conf({**p.refine, "num_threads": snakemake.threads})
    mesh = snakemake.input.get("tiles", snakemake.input.get("mesh"))
    invsfm = job_renderer(conf.views, snakemake.input, p.invsfm)  # None with the mesh view alone
    record, table, fig = query_job(
        io.read_json(snakemake.input.initial), p.image, mesh, conf, tiles=p.get("tiles"), invsfm=invsfm
    )
    write_query_outputs(record, table, fig, out.json, out.inliers, out.figure)
