"""Snakemake entry point of rule gt_floor (see refpose.gt.floor)."""

import logging
import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)


import torch

from refpose import io
from refpose.figures import cumulative_plot
from refpose.gt.floor import FLOOR_THRESHOLDS, curves, evaluate, refine_from_truth
from refpose.invsfm import job_renderer
from refpose.refine import RefineConf
from refpose.smk import rule_log

log = logging.getLogger("refpose.gt")

with rule_log(snakemake):
    inp, p, out = snakemake.input, snakemake.params, snakemake.output
    torch.set_num_threads(snakemake.threads)
    conf = RefineConf.from_conf({**p.refine, "num_threads": snakemake.threads})
    mesh = inp.get("tiles", inp.get("mesh"))
    truth = io.read_poses(inp.gt_poses)
    inits = [io.read_json(f) for f in inp.initial]
    records = refine_from_truth(inits, p.images, truth, mesh, conf, p.get("tiles"), job_renderer(conf.views, inp, p.invsfm))
    refined = io.read_json(inp.gt_refine)
    rep = evaluate(records, truth, refined)
    for k, v in rep.items():
        if not isinstance(v, dict):
            log.info(f"{k}: {v}")
    io.write_json(out.report, rep)
    title = f"{snakemake.wildcards.ds}: refined poses against the truth, from the initial and from the true poses"
    with io.atomic_path(out.figure) as tmp:
        cumulative_plot(curves(rep, refined), tmp, title, thresholds=FLOOR_THRESHOLDS)
