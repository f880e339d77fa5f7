"""The MVS workspace: undistorted pinhole views of the extended model (pycolmap), their source views
chosen by covisibility and triangulation angle, and their depth ranges from the sparse points."""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pycolmap

from .. import io


@dataclass
class View:
    name: str
    K: np.ndarray            # 3×3, COLMAP pixel convention (pixel centres at +0.5)
    R: np.ndarray            # world → camera
    t: np.ndarray
    width: int
    height: int
    depth_range: tuple[float, float] | None = None
    sources: list[str] = field(default_factory=list)

    @property
    def center(self) -> np.ndarray:
        return -self.R.T @ self.t


def undistort(model: Path, images: Path, out: Path, names: list[str], max_image_size: int, num_threads: int = 2) -> None:
    """pycolmap's undistortion of ``names`` into a COLMAP workspace ``out`` (images/, sparse/), scaled to
    at most ``max_image_size`` pixels on the long side."""
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    opts = pycolmap.UndistortCameraOptions()
    opts.max_image_size = max_image_size
    pycolmap.undistort_images(str(out), str(model), str(images), image_names=list(names), undistort_options=opts,
                              num_threads=num_threads)


def load_views(workspace: Path) -> tuple[dict[str, View], "pycolmap.Reconstruction"]:
    rec = pycolmap.Reconstruction(str(workspace / "sparse"))
    views = {}
    for im in rec.images.values():
        if not im.has_pose:
            continue
        cam = rec.cameras[im.camera_id]
        M = im.cam_from_world().matrix()
        views[im.name] = View(im.name, np.asarray(cam.calibration_matrix(), float), M[:, :3].copy(), M[:, 3].copy(),
                              cam.width, cam.height)
    return views, rec


def select_sources(rec, views: dict[str, View], n: int = 4, min_angle_deg: float = 3.0, max_angle_deg: float = 45.0,
                   min_shared: int = 20) -> None:
    """Source views of every view: the ``n`` views with the highest score Σ over shared sparse points of
    a weight that favours triangulation angles between ``min_angle_deg`` and ``max_angle_deg`` (COLMAP's
    and MVSNet's heuristic); fewer than ``min_shared`` shared points do not count."""
    name_of = {im.image_id: im.name for im in rec.images.values() if im.name in views}
    centers = {i: views[n_].center for i, n_ in name_of.items()}
    score: dict[tuple[int, int], float] = {}
    count: dict[tuple[int, int], int] = {}
    lo, hi = np.radians(min_angle_deg), np.radians(max_angle_deg)
    for p in rec.points3D.values():
        ids = sorted({e.image_id for e in p.track.elements if e.image_id in name_of})
        if len(ids) < 2:
            continue
        rays = {i: (p.xyz - centers[i]) / np.linalg.norm(p.xyz - centers[i]) for i in ids}
        for a in range(len(ids)):
            for b in range(a + 1, len(ids)):
                i, j = ids[a], ids[b]
                ang = np.arccos(np.clip(rays[i] @ rays[j], -1, 1))
                w = 1.0 if lo <= ang <= hi else (ang / lo) ** 2 if ang < lo else np.exp(-((ang - hi) / lo) ** 2)
                score[(i, j)] = score.get((i, j), 0.0) + w
                count[(i, j)] = count.get((i, j), 0) + 1
    for i, name in name_of.items():
        cands = []
        for (a, b), s in score.items():
            if i in (a, b) and count[(a, b)] >= min_shared:
                cands.append((s, name_of[b if a == i else a]))
        views[name].sources = [nm for _, nm in sorted(cands, reverse=True)[:n]]


def depth_ranges(rec, views: dict[str, View], near: float = 0.5, far: float = 1.5, min_depth: float = 1.0,
                 min_points: int = 10) -> None:
    """Depth range of each view from the depths of the sparse points it observes: from ``near`` × the
    1st percentile (weakly textured surfaces in front have no sparse points; at least ``min_depth``) to
    ``far`` × the 99th."""
    for im in rec.images.values():
        v = views.get(im.name)
        if v is None:
            continue
        X = np.array([rec.points3D[p.point3D_id].xyz for p in im.points2D if p.has_point3D()]).reshape(-1, 3)
        z = (X @ v.R.T + v.t)[:, 2] if len(X) else np.zeros(0)
        z = z[z > 0]
        if len(z) < min_points:
            v.depth_range = None
            continue
        lo, hi = np.percentile(z, [1, 99])
        v.depth_range = (float(max(min_depth, lo * near)), float(hi * far))


def read_gray(workspace: Path, name: str) -> np.ndarray:
    return io.read_image(workspace / "images" / name, grayscale=True).astype(np.float32) / 255.0


def read_rgb(workspace: Path, name: str) -> np.ndarray:
    return io.read_image(workspace / "images" / name)
