"""The MVS workspace: undistorted pinhole views of the extended model (pycolmap), their source views
chosen by covisibility and triangulation angle, and their depth ranges from the sparse points."""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pycolmap

from .. import io
from ..cameras import pinhole_rays
from ..poses import camera_center, to_camera


@dataclass
class View:
    name: str
    K: np.ndarray  # 3×3, COLMAP pixel convention (pixel centres at +0.5)
    R: np.ndarray  # world → camera
    t: np.ndarray
    width: int
    height: int
    depth_range: tuple[float, float] | None = None
    sources: list[str] = field(default_factory=list)
    families: list = field(default_factory=list)  # (camera-frame unit normal n, δ0, δ1): planes n·X = δ to sweep

    @property
    def center(self) -> np.ndarray:
        return camera_center(self.R, self.t)


def undistort(model: Path, images: Path, out: Path, names: list[str], max_image_size: int, num_threads: int = 2) -> None:
    """pycolmap's undistortion of ``names`` into a COLMAP workspace ``out`` (images/, sparse/), scaled to
    at most ``max_image_size`` pixels on the long side."""
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    opts = pycolmap.UndistortCameraOptions()
    opts.max_image_size = max_image_size
    pycolmap.undistort_images(
        str(out), str(model), str(images), image_names=list(names), undistort_options=opts, num_threads=num_threads
    )


def load_views(workspace: Path) -> tuple[dict[str, View], "pycolmap.Reconstruction"]:
    rec = pycolmap.Reconstruction(str(workspace / "sparse"))
    views = {}
    for im in rec.images.values():
        if not im.has_pose:
            continue
        cam = rec.cameras[im.camera_id]
        M = im.cam_from_world().matrix()
        views[im.name] = View(
            im.name, np.asarray(cam.calibration_matrix(), float), M[:, :3].copy(), M[:, 3].copy(), cam.width, cam.height
        )
    return views, rec


def select_sources(
    rec,
    views: dict[str, View],
    n: int = 4,
    min_angle_deg: float = 3.0,
    max_angle_deg: float = 45.0,
    min_shared: int = 20,
    near: int = 0,
    max_axis_angle_deg: float = 45.0,
    min_baseline: float = 0.3,
    coverage: bool = False,
) -> None:
    """Source views of every view: the ``n`` views with the highest score Σ over shared sparse points of
    a weight that favours triangulation angles between ``min_angle_deg`` and ``max_angle_deg`` (COLMAP's
    and MVSNet's heuristic); fewer than ``min_shared`` shared points do not count.

    With ``near`` > 0, that many of the ``n`` are instead the nearest views (at least ``min_baseline``
    away) that look the same way (optical axes less than ``max_axis_angle_deg`` apart). The score
    counts sparse points, and a street view's sparse points lie mostly on the textured far scene, where a
    view a metre away triangulates at under 3°: the score passes over exactly the views that see the
    weakly textured wall beside the camera.

    With ``coverage``, the views after the nearest ones are chosen greedily for what they add: each
    shared point counts with its angle weight for the first two chosen views that see it, and a tenth
    of that for every further one. A top-``n`` ranking by score picks views that all see the middle
    of the image; the periphery (the street at the image's bottom corners, a facade at its edge), which
    only a view or two see, then has no pair of sources, and the best-2 matching cost never accepts it."""
    name_of = {im.image_id: im.name for im in rec.images.values() if im.name in views}
    centers = {i: views[n_].center for i, n_ in name_of.items()}
    score: dict[tuple[int, int], float] = {}
    count: dict[tuple[int, int], int] = {}
    shared: dict[tuple[int, int], list] = {}  # with coverage: (point, weight) of each pair, keyed as score
    lo, hi = np.radians(min_angle_deg), np.radians(max_angle_deg)
    for pid, p in rec.points3D.items():
        ids = sorted({e.image_id for e in p.track.elements if e.image_id in name_of})
        if len(ids) < 2:
            continue
        rays = {i: (p.xyz - centers[i]) / np.linalg.norm(p.xyz - centers[i]) for i in ids}
        for a in range(len(ids)):
            for b in range(a + 1, len(ids)):
                i, j = ids[a], ids[b]
                ang = np.arccos(np.clip(rays[i] @ rays[j], -1, 1))
                w = 1.0 if lo <= ang <= hi else (ang / lo) ** 2 if ang < lo else np.exp(-(((ang - hi) / lo) ** 2))
                score[(i, j)] = score.get((i, j), 0.0) + w
                count[(i, j)] = count.get((i, j), 0) + 1
                if coverage:
                    shared.setdefault((i, j), []).append((pid, w))
    id_of = {nm: i for i, nm in name_of.items()}
    for i, name in name_of.items():
        cands = []
        for (a, b), s in score.items():
            if i in (a, b) and count[(a, b)] >= min_shared:
                cands.append((s, name_of[b if a == i else a]))
        ranked = [nm for _, nm in sorted(cands, reverse=True)]
        if near <= 0 and not coverage:
            views[name].sources = ranked[:n]
            continue
        v = views[name]
        dist = {
            m: float(np.linalg.norm(o.center - v.center))
            for m, o in views.items()
            if m != name and o.R[2] @ v.R[2] > np.cos(np.radians(max_axis_angle_deg))
        }
        chosen = sorted((m for m, d in dist.items() if d >= min_baseline), key=lambda m: (dist[m], m))[: min(near, n)]
        if coverage:
            chosen += _greedy_cover(
                i, [id_of[m] for m in chosen], [id_of[m] for m in ranked if m not in chosen], shared, n - len(chosen), name_of
            )
        else:
            chosen += [m for m in ranked if m not in chosen][: n - len(chosen)]
        v.sources = chosen


def _greedy_cover(i: int, chosen: list[int], cands: list[int], shared: dict, k: int, name_of: dict) -> list[str]:
    """Up to ``k`` of ``cands`` (image ids, best score first), each the one that adds most to the
    coverage of ``i``'s shared points: a point's weight counts for its first two views, a tenth of it
    for each further one (see :func:`select_sources`; ``shared`` is keyed by ordered id pairs)."""

    def points(c):
        return shared.get((min(i, c), max(i, c)), ())

    cover: dict[int, int] = {}

    def add(c):
        for pid, _ in points(c):
            cover[pid] = cover.get(pid, 0) + 1

    for c in chosen:
        add(c)
    out, left = [], list(cands)
    for _ in range(min(k, len(left))):
        gains = [sum(w * (1.0 if cover.get(pid, 0) < 2 else 0.1) for pid, w in points(c)) for c in left]
        c = left.pop(int(np.argmax(gains)))  # ties: the better-ranked candidate
        out.append(name_of[c])
        add(c)
    return out


def depth_ranges(
    rec,
    views: dict[str, View],
    near: float = 0.5,
    far: float = 1.5,
    min_depth: float = 1.0,
    min_points: int = 10,
    directions: np.ndarray | None = None,
    min_family_pixels: float = 0.1,
    min_plane_distance: float = 1.0,
) -> None:
    """Depth range of each view from the depths of the sparse points it observes: from ``near`` × the
    1st percentile (weakly textured surfaces in front have no sparse points; at least ``min_depth``) to
    ``far`` × the 99th. With ``directions`` (world unit vectors, :func:`dominant_directions`), also the
    view's plane families: for each direction and sign, camera-frame normal n and the range of δ (n·X = δ)
    of the points in front of such planes, the same way but from at least ``min_plane_distance`` (the
    planes are uniform in 1/δ: a nearer start would spend most of them within a metre of the camera);
    a family needs ``min_points`` points and ``min_family_pixels`` of the image where its planes lie in
    front of the camera."""
    for im in rec.images.values():
        v = views.get(im.name)
        if v is None:
            continue
        X = np.array([rec.points3D[p.point3D_id].xyz for p in im.points2D if p.has_point3D()]).reshape(-1, 3)
        Xc = to_camera(X, v.R, v.t)
        z = Xc[:, 2]
        Xc = Xc[z > 0]
        z = z[z > 0]
        v.families = []
        if len(z) < min_points:
            v.depth_range = None
            continue
        lo, hi = np.percentile(z, [1, 99])
        v.depth_range = (float(max(min_depth, lo * near)), float(hi * far))
        if directions is None:
            continue
        u, w_ = np.meshgrid(np.linspace(0.5, v.width - 0.5, 32), np.linspace(0.5, v.height - 0.5, 24))
        rays = pinhole_rays(v.K, np.stack([u, w_], -1).reshape(-1, 2))
        for d in directions:
            for sign in (1.0, -1.0):
                n = sign * (v.R @ d)
                if abs(n[2]) > 0.95:  # nearly fronto-parallel: the fronto family covers it
                    continue
                delta = Xc @ n
                delta = delta[delta > 0.2]
                if len(delta) < min_points or np.mean(rays @ n > 0.02) < min_family_pixels:
                    continue
                lo, hi = np.percentile(delta, [1, 99])
                v.families.append((n, float(max(min_plane_distance, lo * near)), float(hi * far)))


def dominant_directions(rec, views: dict[str, View], max_facades: int = 2) -> np.ndarray:
    """:func:`plane_directions` of the sparse model ``rec`` (points seen by at least 3 images) and the
    views' image y axes."""
    P = np.array([p.xyz for p in rec.points3D.values() if p.track.length() >= 3]).reshape(-1, 3)
    return plane_directions(P, np.array([v.R[1] for v in views.values()]).reshape(-1, 3), max_facades)


def plane_directions(points: np.ndarray, y_axes: np.ndarray, max_facades: int = 2, k: int = 12) -> np.ndarray:
    """World unit vectors of a scene's dominant plane orientations: the up direction (against the mean
    image y axis ``y_axes`` of the views, world frame: street-level photos are taken upright) and up to
    ``max_facades`` horizontal normals of vertical structure, the peaks of the azimuth histogram (modulo
    180°, peaks at least 20° apart) of the local normals of ``points`` (PCA of their ``k`` nearest
    neighbours, where planar). Empty when the views are not upright enough to tell up."""
    from scipy.spatial import cKDTree

    m = y_axes.mean(axis=0) if len(y_axes) >= 2 else np.zeros(3)
    if np.linalg.norm(m) < 0.7:
        return np.zeros((0, 3))
    up = -m / np.linalg.norm(m)
    out = [up]
    if len(points) < 50:
        return np.array(out)
    _, nn = cKDTree(points).query(points, k=min(k, len(points)))
    Q = points[nn] - points[nn].mean(axis=1, keepdims=True)
    ev, evec = np.linalg.eigh(np.einsum("nki,nkj->nij", Q, Q))
    normal = evec[:, :, 0]
    vertical = (ev[:, 0] < 0.05 * ev[:, 1]) & (np.abs(normal @ up) < 0.2)
    e1 = np.cross(up, [1.0, 0, 0] if abs(up[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    az = np.degrees(np.arctan2(normal[vertical] @ e2, normal[vertical] @ e1)) % 180.0
    hist = np.bincount(az.astype(int) % 180, minlength=180).astype(float)
    hist = np.convolve(np.r_[hist[-3:], hist, hist[:3]], np.ones(7) / 7, mode="same")[3:-3]
    first = hist.max()
    for _ in range(max_facades):
        i = int(np.argmax(hist))
        if hist[i] <= 0 or hist[i] < 0.25 * first:
            break
        near = np.abs((az - (i + 0.5) + 90.0) % 180.0 - 90.0) < 4.0  # refine: the mean azimuth near the peak
        a = 0.5 * np.angle(np.mean(np.exp(2j * np.radians(az[near])))) if near.any() else np.radians(i + 0.5)
        out.append(np.cos(a) * e1 + np.sin(a) * e2)
        hist[[j % 180 for j in range(i - 20, i + 21)]] = 0
    return np.array(out)


def read_gray(workspace: Path, name: str) -> np.ndarray:
    return io.read_image(workspace / "images" / name, grayscale=True).astype(np.float32) / 255.0


def read_rgb(workspace: Path, name: str) -> np.ndarray:
    return io.read_image(workspace / "images" / name)
