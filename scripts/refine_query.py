"""Snakemake entry point of rule refine_query: one night query (see refpose.refine.run_query)."""
import logging
import sys

sys.path.insert(0, str(__import__('pathlib').Path(snakemake.scriptdir).parent))  # noqa: F821  refpose without installing it (conda envs)

import torch

from refpose import io
from refpose.cameras import make_camera
from refpose.poses import Pose
from refpose.refine import RefineConf, run_query
from refpose.smk import rule_log

with rule_log(snakemake):  # noqa: F821
    p = snakemake.params  # noqa: F821
    torch.set_num_threads(snakemake.threads)  # noqa: F821
    conf = RefineConf.from_conf({**p.refine, "num_threads": snakemake.threads})  # noqa: F821
    cam = p.spec["camera"]
    camera = make_camera(cam["model"], cam["width"], cam["height"], cam["params"])
    init = p.spec["initial"]
    pose = None if init is None else Pose.from_record(init)
    logging.getLogger("refpose.refine").info(f"{p.query}: features {conf.features}, renderer {conf.renderer}, "
                                             f"initial pose from {p.spec['source']}")
    out, table, fig = run_query(p.query, p.image, camera, pose, snakemake.input.mesh, conf)  # noqa: F821
    out["initial_source"] = p.spec["source"]
    with io.atomic_path(snakemake.output.inliers) as tmp:  # noqa: F821
        table.to_parquet(tmp, index=False)
    io.write_image(snakemake.output.figure, fig, quality=90)  # noqa: F821
    io.write_json(snakemake.output.json, out)  # noqa: F821  last: its presence means the query is done
