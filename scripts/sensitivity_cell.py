"""Snakemake entry point of rule sensitivity_cell: one query's starts in one cell of the grid of initial
pose errors, each refined (see refpose.sensitivity)."""

import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

import torch

from refpose import io
from refpose.errors import InputError
from refpose.invsfm import job_renderer
from refpose.poses import Pose
from refpose.refine import RefineConf
from refpose.refine.job import make_refiner
from refpose.sensitivity import SensitivityConf, no_reference, run_cell
from refpose.smk import rule_log

with rule_log(snakemake):
    inp, p = snakemake.input, snakemake.params
    torch.set_num_threads(snakemake.threads)
    conf = SensitivityConf.from_conf(p.conf)
    rconf = RefineConf.from_conf({**p.refine, "fallback_features": None, "num_threads": snakemake.threads})
    init = io.read_json(inp.initial)
    name, cell = init["query"], snakemake.wildcards.cell
    reference, why = None, None
    if "truth" in inp.keys():  # a dataset with ground truth: around the true pose
        truth = io.read_poses(inp.truth)
        reference = truth.get(name)
        why = None if reference else f"{name} has no line in {inp.truth}"
    else:  # around the reference pose, where the refinement accepted one
        rec = io.read_json(inp.refined)
        if rec["status"] == "accepted":
            reference = Pose.from_record(rec["pose"])
        else:
            why = f"its refinement {rec['status']}: {rec['reason']}"
    try:
        camera = io.camera_from_record(init["camera"])
    except InputError as e:
        camera, why = None, f"its line in queries_with_intrinsics.txt: {e}"
    if reference is None or camera is None:
        out = no_reference(name, cell, why)
    else:
        refiner = make_refiner(inp.mesh, rconf, invsfm=job_renderer(rconf.views, inp, p.invsfm))
        out = run_cell(refiner, io.read_image(p.image), camera, reference, name, cell, conf)
    io.write_json(snakemake.output[0], out)
