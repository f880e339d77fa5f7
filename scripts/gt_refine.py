"""Snakemake entry point of rule gt_refine (see refpose.gt.refine)."""

import logging
import sys

sys.path.insert(0, str(__import__('pathlib').Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)


from refpose import io
from refpose.gt.refine import add_mesh_in_view, evaluate, mesh_in_view
from refpose.smk import rule_log

log = logging.getLogger("refpose.gt")

with rule_log(snakemake):
    summary = io.read_json(snakemake.input.summary)
    truth = io.read_poses(snakemake.input.gt_poses)
    rep = evaluate(summary, io.read_poses(snakemake.input.poses), truth)
    in_view = {}
    if "gt_mesh" in snakemake.input.keys():  # the mesh each query sees from its true pose
        from refpose.render import make_renderer

        cameras = io.read_cameras(snakemake.input.queries)
        mesh, true = (make_renderer("raycast", p) for p in (snakemake.input.mesh, snakemake.input.gt_mesh))
        for q in summary["queries"]:
            if q in truth and q in cameras:
                in_view[q] = mesh_in_view(mesh, true, cameras[q], truth[q])
                log.info(f"{q}: mesh at the true pose {in_view[q]}")
    rep = add_mesh_in_view(rep, summary, in_view)
    for k, v in rep.items():
        if not isinstance(v, dict):
            log.info(f"{k}: {v}")
    io.write_json(snakemake.output[0], rep)
