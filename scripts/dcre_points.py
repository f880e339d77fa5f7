"""Snakemake entry point of rules dcre_points and twin_dcre_points (one query) and dcre_batch (the queries
of a batch, refine.group_size > 1, into its folder as <query>.parquet): the mesh rendered at a reference
pose (refine/<query>.json's pose, initial/<query>.json's or the truth's) and back-projected on every
params.stride-th pixel (refpose.evaluate.dcre). A query without that pose gets an empty table."""

import contextlib
import sys
from pathlib import Path

sys.path.insert(0, str(Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from refpose import io
from refpose.evaluate.dcre import write_points
from refpose.poses import Pose
from refpose.smk import rule_log

with rule_log(snakemake):
    inp, p, out = snakemake.input, snakemake.params, snakemake.output
    batch = "batch" in out.keys()
    initials = list(inp.initial) if batch else [inp.initial]
    truth = io.read_poses(inp.gt_poses) if "gt_poses" in inp.keys() else None
    pose_files = [None] * len(initials) if truth is not None else (list(inp.pose) if batch else [inp.pose])
    with io.atomic_dir(out.batch) if batch else contextlib.nullcontext() as folder:
        outs = [Path(folder) / f"{q}.parquet" for q in p.queries] if batch else [out[0]]
        jobs = []
        for initial_file, pose_file, out_file in zip(initials, pose_files, outs, strict=True):
            initial = io.read_json(initial_file)
            query = initial["query"]
            camera = io.camera_from_record(initial["camera"], initial_file)
            if truth is not None:
                pose, source = truth.get(query), "the true pose"
            else:
                rec = io.read_json(pose_file)
                pose, source = (Pose.from_record(rec["pose"]) if rec.get("pose") else None), pose_file
            jobs.append((query, camera, pose, source, out_file))
        write_points(jobs, inp.mesh, p.renderer, p.stride)
