"""Snakemake entry point of rule refine_query: one night query (see refpose.refine.run_query)."""

import logging
import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)


import torch

from refpose import io
from refpose.errors import InputError
from refpose.invsfm import job_renderer
from refpose.poses import Pose
from refpose.refine import RefineConf, not_refined, run_query
from refpose.smk import rule_log

with rule_log(snakemake):
    p = snakemake.params
    torch.set_num_threads(snakemake.threads)
    conf = RefineConf.from_conf({**p.refine, "num_threads": snakemake.threads})
    init = io.read_json(snakemake.input.initial)
    name, cam = init["query"], init["camera"]
    size = (cam["width"], cam["height"]) if cam and cam["width"] > 0 and cam["height"] > 0 else None
    try:
        camera = io.camera_from_record(cam)
    except InputError as e:  # bad intrinsics fail this query only
        camera, why = None, f"its line in queries_with_intrinsics.txt: {e}"
    if init["pose"] is None:  # no initial pose: this query is skipped, with the reason
        out, table, fig = not_refined(name, size, conf, "skipped", f"no initial pose: {init['reason']}")
    elif camera is None:
        out, table, fig = not_refined(name, size, conf, "failed", why, Pose.from_record(init["pose"]))
    else:
        logging.getLogger("refpose.refine").info(
            f"{name}: features {conf.features}, renderer {conf.renderer}, initial pose from {init['source']}"
        )
        invsfm = job_renderer(conf.views, snakemake.input, p.invsfm)  # None with the mesh view alone
        out, table, fig = run_query(
            name, p.image, camera, Pose.from_record(init["pose"]), snakemake.input.mesh, conf, invsfm=invsfm
        )
    out["initial_source"] = init["source"]
    with io.atomic_path(snakemake.output.inliers) as tmp:
        table.to_parquet(tmp, index=False)
    io.write_image(snakemake.output.figure, fig, quality=90)
    io.write_json(snakemake.output.json, out)  # last: its presence means the query is done
