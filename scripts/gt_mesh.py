"""Snakemake entry point of rule gt_mesh (see refpose.gt.mesh)."""

import logging
import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from pathlib import Path

from refpose import io
from refpose.figures import mesh_error_map
from refpose.gt.common import MESH_TOLERANCE_M
from refpose.gt.mesh import evaluate
from refpose.smk import read_input, rule_log

log = logging.getLogger("refpose.gt")

with rule_log(snakemake):
    inp, out = snakemake.input, snakemake.output
    samples = {}
    rep = evaluate(
        Path(inp.gt_mesh),
        Path(inp.mesh),
        read_input(snakemake, "db_intrinsics", io.read_cameras, {}),
        io.read_poses(inp.gt_poses),
        io.read_image_list(inp.db),
        surface_classes=read_input(snakemake, "surface_classes", Path),
        samples=samples,
    )
    for k, v in rep.items():
        log.info(f"{k}: {v}")
    title = (
        f"{snakemake.wildcards.ds}: the mesh against the true surface (completeness {rep['completeness_10cm']:.3f}, "
        f"accuracy p90 {rep['accuracy_p90_m']:.3f} m)"
        if rep["n_faces"]
        else f"{snakemake.wildcards.ds}: the mesh has no faces"
    )
    with io.atomic_path(out.figure) as tmp:
        mesh_error_map(samples, tmp, title, tolerance_m=MESH_TOLERANCE_M)
    io.write_json(out.report, rep)
