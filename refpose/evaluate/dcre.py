"""The DCRE points of one query (Brachmann et al., ICCV 2021): the mesh rendered at the reference pose
with the query's camera, and the world point of every ``stride``-th pixel that sees the surface.

The grid: the pixels (stride·i + stride//2, stride·j + stride//2), i.e. the middle of every
stride × stride block, at their centres in COLMAP's convention (+0.5); stride 1 is every pixel.
docs/evaluate.md has the measured difference of stride 8 to the full grid. Scoring then only
projects these points with the submitted pose (:func:`refpose.evaluate.metrics.displacements`)."""

from __future__ import annotations

import numpy as np

from ..cameras import COLMAP_FROM_OPENCV, backproject
from ..poses import Pose


def grid_points(depth: np.ndarray, camera, pose: Pose, stride: int = 8):
    """(uv (M, 2), world points (M, 3)) of the subsampled pixels of ``depth`` (H × W z-depth at the
    pixel centres, NaN where no surface) rendered at ``pose`` with ``camera``."""
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    o = stride // 2
    d = depth[o::stride, o::stride]
    j, i = np.nonzero(np.isfinite(d) & (d > 0))
    z = d[j, i].astype(np.float64)
    uv = np.stack([i * stride + o, j * stride + o], 1).astype(np.float64) + COLMAP_FROM_OPENCV
    return uv, pose.to_world(backproject(camera, uv, z))


def render_points(renderer, camera, pose: Pose, stride: int = 8):
    """:func:`grid_points` of the depth ``renderer`` (refpose.render) renders at ``pose``."""
    _, depth = renderer.render(camera, pose)
    return grid_points(depth, camera, pose, stride)


def points_table(uv, X):
    import pandas as pd

    return pd.DataFrame({"u": uv[:, 0], "v": uv[:, 1], "X": X[:, 0], "Y": X[:, 1], "Z": X[:, 2]})


def write_points(jobs, mesh_path, backend: str = "pyrender", stride: int = 8) -> None:
    """Each job's DCRE points table: ``jobs`` is a list of (query, its camera, its reference pose or None,
    where the pose came from (for the log), output path), all rendered from the mesh ``mesh_path`` with
    one ``backend`` renderer (refpose.render), made at the first pose: rule dcre_points writes one query's
    table, rule dcre_batch those of a batch (refine.group_size). A query without a pose gets an empty table."""
    import logging

    from ..io import atomic_path
    from ..render import make_renderer

    log = logging.getLogger("refpose.evaluate")
    renderer = None
    for i, (query, camera, pose, source, out) in enumerate(jobs, 1):
        if pose is None:
            log.info(f"{query}: no pose in {source}: no DCRE points")
            uv, X = np.zeros((0, 2)), np.zeros((0, 3))
        else:
            if renderer is None:
                renderer = make_renderer(backend, mesh_path)
            uv, X = render_points(renderer, camera, pose, stride)
            n = len(range(stride // 2, camera.width, stride)) * len(range(stride // 2, camera.height, stride))
            log.info(
                f"{query}: {len(X)} of {n} grid pixels (every {stride}th) see the mesh at {source}"
                + (f" ({i}/{len(jobs)})" if len(jobs) > 1 else "")
            )
        with atomic_path(out) as tmp:
            points_table(uv, X).to_parquet(tmp, index=False)
