"""Plane-sweep depth maps on the CPU, coarse to fine, along several plane directions.

Hypotheses are planes. For each, every source view is sampled at the pixels the plane projects to
(OpenCV remap), a windowed NCC (or census) cost is computed against the reference, and the best k
sources count at each pixel (robust to occlusion).

* **Coarse**, at ``coarse_scale`` of the view's resolution: sweeps of *plane families*, aggregated
  semi-globally (SGM) over the planes of each family. One family is fronto-parallel (uniform in inverse
  depth over the view's depth range); the others are parallel to the scene's dominant directions
  (:func:`refpose.mvs.workspace.dominant_directions`: the ground and the main facade orientations),
  uniform in inverse plane distance. A family's planes warp the matching window the way such a surface
  does, so a street seen at a grazing angle or a facade seen obliquely matches as well as a wall seen
  head-on (Gallup et al., CVPR 2007). Each pixel takes the family whose aggregated cost is lowest.
* **Fine**, at full resolution: per-pixel hypotheses around the upsampled coarse inverse depth (the
  window follows the coarse surface), again with SGM, then a parabola fit gives the sub-step value.
  Pixels with a high matching cost, or whose fine minimum is at the edge of its search window, are
  rejected. Running the coarse sweep at half resolution also doubles its window's reach on the scene,
  which helps on weak texture, and makes the extra families affordable."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from ..cameras import COLMAP_FROM_OPENCV
from ..poses import to_world
from . import stereo
from .conf import StereoConf
from .fusion import _project, backproject
from .workspace import View


def scaled(v: View, gray: np.ndarray, scale: float) -> tuple[View, np.ndarray]:
    """``v`` and its image at ``scale`` of their resolution (COLMAP pixel convention: the image
    rectangle maps onto the scaled one exactly)."""
    if scale == 1.0:
        return v, gray
    H, W = gray.shape
    w, h = max(8, round(W * scale)), max(8, round(H * scale))
    K = np.diag([w / W, h / H, 1.0]) @ v.K
    return dataclasses.replace(v, K=K, width=w, height=h), cv2.resize(gray, (w, h), interpolation=cv2.INTER_AREA)


class Sweep:
    """The reference view and its sources, prepared once: the cost's reference statistics or census
    codes, per-pixel rays."""

    def __init__(self, ref: View, ref_gray: np.ndarray, sources: list[tuple[View, np.ndarray]], conf: StereoConf):
        self.ref, self.conf = ref, conf
        self.H, self.W = ref_gray.shape
        self.use_census, self.use_ncc = conf.cost in ("census", "both"), conf.cost in ("ncc", "both")
        # only the cost in use is prepared (census codes of every source are the expensive part)
        self.census = stereo.Census(ref_gray, conf.census_radius) if self.use_census else None
        self.ncc = stereo.NCC(ref_gray, conf.ncc_window, conf.ncc_eps) if self.use_ncc else None
        u, v = np.meshgrid(np.arange(self.W) + COLMAP_FROM_OPENCV, np.arange(self.H) + COLMAP_FROM_OPENCV)
        pix = np.stack([u, v, np.ones_like(u)], 0).reshape(3, -1)  # COLMAP pixel coordinates
        self.rays = (np.linalg.inv(ref.K) @ pix).reshape(3, self.H, self.W).astype(np.float32)  # z = 1
        self.src = []
        for sv, g in sources:
            R = sv.R @ ref.R.T
            t = sv.t - R @ ref.t
            a = (
                (sv.K @ R @ np.linalg.inv(ref.K) @ pix).astype(np.float32).reshape(3, self.H, self.W)
            )  # x_s ∝ a + w·b, w = 1/depth
            b = (sv.K @ t).astype(np.float32)
            code = (
                stereo.census_code(g, conf.census_radius).view(np.uint16).reshape(g.shape[0], g.shape[1], 4)
                if self.use_census
                else None
            )
            self.src.append((a, b, code, g.astype(np.float32), g.shape))
        self.k = min(conf.best_k, len(self.src))

    def cost(self, w: np.ndarray) -> np.ndarray:
        """Best-k matching cost of the inverse depth ``w`` (scalar, or H×W per pixel; w ≤ 0 is no
        hypothesis and costs 1)."""
        H, W = self.H, self.W
        w = np.ascontiguousarray(np.broadcast_to(np.asarray(w, np.float32), (H, W)))
        none = ~(w > 0)
        use_census, use_ncc = self.use_census, self.use_ncc
        k, n = self.k, len(self.src)
        # the best k of the n sources, kept as running minima (k = 1, 2) instead of a partition of all n
        best = [np.full((H, W), np.inf, np.float32) for _ in range(k)] if k <= 2 else None
        total = np.zeros((H, W), np.float32) if k == n and best is None else None
        per = np.empty((n, H, W), np.float32) if best is None and total is None else None
        mx, my, den, tmp = (np.empty((H, W), np.float32) for _ in range(4))
        # sources that see each pixel at this hypothesis, when a single one may count on its own
        single = k == 2 and self.conf.single_source_penalty >= 0
        seeing = np.zeros((H, W), np.uint8) if single else None
        for s, (a, b, code, gray, (h, wd)) in enumerate(self.src):
            # x_s = (a + w·b) / (a_z + w·b_z), in place (this runs for every plane and source)
            np.multiply(w, b[2], out=den)
            den += a[2]
            bad = ~(den > 0)
            bad |= none
            with np.errstate(divide="ignore", invalid="ignore"):
                np.divide(1.0, den, out=den)
                for m, i in ((mx, 0), (my, 1)):
                    np.multiply(w, b[i], out=m)
                    m += a[i]
                    m *= den
                    m -= 0.5
            bad |= ~(mx > -0.5)
            bad |= ~(mx < wd - 0.5)
            bad |= ~(my > -0.5)
            bad |= ~(my < h - 0.5)
            np.copyto(mx, -10, where=bad)
            np.copyto(my, -10, where=bad)
            c = np.zeros((H, W), np.float32)
            if use_census:
                warped = cv2.remap(code, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                c += self.census.cost(np.ascontiguousarray(warped).view(np.uint32).reshape(H, W, 2))
            if use_ncc:
                warped = cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                c += 0.5 * self.ncc.cost(warped, ~bad)
            if use_census and use_ncc:
                c *= 0.5
            np.copyto(c, 1.0, where=bad)  # outside that source: worse than any match, so the best k skip it
            if single:
                seeing += ~bad
            if best is not None:
                if k == 2:
                    np.maximum(best[0], c, out=tmp)
                    np.minimum(best[1], tmp, out=best[1])
                np.minimum(best[0], c, out=best[0])
            elif total is not None:
                total += c
            else:
                per[s] = c
        if best is not None:
            if k == 1:
                return best[0]
            out = (best[0] + best[1]) * 0.5
            if single:
                # the periphery of the view that only one source sees: that source's cost, penalised
                # (a single source gives no protection against occlusion, and a lower cost than the mean of two)
                np.copyto(out, np.minimum(best[0] + np.float32(self.conf.single_source_penalty), 1.0), where=seeing == 1)
            return out
        if total is not None:
            return total / n
        return np.partition(per, k - 1, axis=0)[:k].mean(axis=0)

    def family_inverse_depth(self, n: np.ndarray, q: np.ndarray | float) -> np.ndarray:
        """Per-pixel inverse depth of the plane n·X = 1/q (camera frame): w = q · (n·ray)."""
        return np.tensordot(np.asarray(n, np.float32), self.rays, 1) * np.asarray(q, np.float32)


FRONTO = np.array([0.0, 0.0, 1.0])  # the fronto-parallel family: n·X = z, so q is the inverse depth


def _sweep_family(sw: Sweep, n: np.ndarray, q: np.ndarray, conf: StereoConf):
    """(per-pixel inverse depth of the winner, its aggregated cost) of the family of planes n·X = 1/q
    (camera frame), ``q`` ascending (far to near)."""
    vol = np.stack([sw.cost(sw.family_inverse_depth(n, qq)) for qq in q])
    sub, c0, _ = stereo.winner_take_all(stereo.sgm(vol, conf.p1, conf.p2, conf.paths))
    # w = q · (n·ray) is linear in q: interpolating q at the sub-plane index interpolates w
    return sw.family_inverse_depth(n, np.interp(sub, np.arange(len(q)), q)), c0


def coarse_inverse_depth(ref: View, ref_gray: np.ndarray, sources: list[tuple[View, np.ndarray]], conf: StereoConf):
    """(inverse depth H×W at the view's resolution, index of the winning family per pixel, the fronto
    sweep's plane step in inverse depth) of the coarse stage."""
    z0, z1 = ref.depth_range
    H, W = ref_gray.shape
    cref, cgray = scaled(ref, ref_gray, conf.coarse_scale)
    csrc = [scaled(v, g, conf.coarse_scale) for v, g in sources]
    sw = Sweep(cref, cgray, csrc, conf)
    inv = np.linspace(1.0 / z1, 1.0 / z0, conf.coarse_planes).astype(np.float32)  # far to near
    families = [(FRONTO, inv)]
    if conf.plane_families:
        families += [(n, np.linspace(1.0 / d1, 1.0 / d0, conf.family_planes)) for n, d0, d1 in ref.families]
    best_w, best_c = _sweep_family(sw, *families[0], conf)
    family = np.zeros(best_w.shape, np.int8)
    for k, (n, q) in enumerate(families[1:], 1):
        w, c = _sweep_family(sw, n, q, conf)
        better = (c < best_c) & (w > 0)
        best_w[better], best_c[better], family[better] = w[better], c[better], k
    if (sw.H, sw.W) != (H, W):
        best_w = cv2.resize(best_w, (W, H), interpolation=cv2.INTER_LINEAR)
        family = cv2.resize(family, (W, H), interpolation=cv2.INTER_NEAREST)
    return best_w, family, float(inv[1] - inv[0])


def depth_map(ref: View, ref_gray: np.ndarray, sources: list[tuple[View, np.ndarray]], conf: StereoConf = StereoConf()):
    """(depth, cost) of ``ref`` (H×W float32, NaN where rejected) from its source views ((View, gray)).
    Needs ``ref.depth_range``; uses ``ref.families`` (plane families) when ``conf.plane_families``."""
    w0, _, plane_step = coarse_inverse_depth(ref, ref_gray, sources, conf)
    w0 = np.maximum(w0, 1e-6)
    sw = Sweep(ref, ref_gray, sources, conf)
    # fine: per-pixel hypotheses around the coarse estimate
    step = plane_step * conf.fine_span / conf.fine_steps
    offs = np.arange(-conf.fine_steps, conf.fine_steps + 1, dtype=np.float32) * step
    fine = np.stack([sw.cost(np.maximum(w0 + o, 1e-6)) for o in offs])
    sub2, _, _ = stereo.winner_take_all(stereo.sgm(fine, conf.p1, conf.p2, conf.paths))
    idx = np.clip(np.round(sub2).astype(int), 0, len(offs) - 1)
    raw = np.take_along_axis(fine, idx[None], 0)[0]
    w = w0 + np.interp(sub2, np.arange(len(offs)), offs).astype(np.float32)
    with np.errstate(divide="ignore"):
        depth = (1.0 / w).astype(np.float32)
    ok = (raw <= conf.max_cost) & (sub2 > 0.5) & (sub2 < len(offs) - 1.5) & (w > 0)
    depth[~ok] = np.nan
    return depth, raw


def splat_inverse_depth(ref: View, src: View, depth: np.ndarray) -> np.ndarray:
    """Inverse depth (H×W of ``ref``, 0 where none) of the surface of ``src``'s depth map seen from
    ``ref``: every valid pixel projected forward, the nearest surface kept per pixel (z-buffer), and the
    one-pixel gaps that forward projection leaves filled from the nearest neighbour."""
    _, Xc = backproject(src, depth)
    p, z = _project(ref, to_world(Xc, src.R, src.t))
    inv = np.zeros((ref.height, ref.width), np.float32)
    with np.errstate(invalid="ignore"):
        front = z > 1e-6
    x, y = np.floor(p[front, 0]).astype(int), np.floor(p[front, 1]).astype(int)
    ok = (x >= 0) & (y >= 0) & (x < ref.width) & (y < ref.height)
    np.maximum.at(inv, (y[ok], x[ok]), (1.0 / z[front][ok]).astype(np.float32))
    hole = inv == 0
    inv[hole] = cv2.dilate(inv, np.ones((3, 3), np.uint8))[hole]
    return inv


def plane_hypothesis(w: np.ndarray, dx: int, dy: int, window: int = 9, min_support: int = 20) -> np.ndarray:
    """For each pixel, the inverse depth that the local plane of the pixel (dx, dy) away predicts (0 where
    there is none). Inverse depth is linear in the image on a plane, so the prediction is that pixel's
    value minus (dx, dy) · its gradient (the mean of central differences over a ``window``² neighbourhood)."""
    H, W = w.shape
    m = (w > 0).astype(np.float32)
    gx = np.zeros_like(w)
    gy = np.zeros_like(w)
    gx[:, 1:-1] = (w[:, 2:] - w[:, :-2]) / 2
    gy[1:-1] = (w[2:] - w[:-2]) / 2
    mg = m.copy()
    mg[:, 1:-1] *= m[:, 2:] * m[:, :-2]
    mg[1:-1] *= m[2:] * m[:-2]
    mg[[0, -1]] = 0
    mg[:, [0, -1]] = 0
    k = (window, window)
    n = cv2.boxFilter(mg, -1, k, normalize=False)
    gx = cv2.boxFilter(gx * mg, -1, k, normalize=False) / np.maximum(n, 1)
    gy = cv2.boxFilter(gy * mg, -1, k, normalize=False) / np.maximum(n, 1)
    pred = np.where((n >= min_support) & (w > 0), w - dx * gx - dy * gy, 0).astype(np.float32)
    out = np.zeros_like(w)
    # out[y, x] = pred[y + dy, x + dx]
    out[max(0, -dy) : H - max(0, dy), max(0, -dx) : W - max(0, dx)] = pred[
        max(0, dy) : H - max(0, -dy), max(0, dx) : W - max(0, -dx)
    ]
    return np.maximum(out, 0)


def propagate(
    ref: View,
    ref_gray: np.ndarray,
    sources: list[tuple[View, np.ndarray]],
    depth: np.ndarray,
    neighbours: list[tuple[View, np.ndarray]],
    conf: StereoConf = StereoConf(),
) -> tuple[np.ndarray, dict]:
    """The second pass over ``ref``'s depth map ``depth`` (NaN where none), once its neighbours
    (``neighbours``: (View, depth map)) have theirs: each pixel keeps the hypothesis of lowest matching
    cost among its own depth, the depths the neighbours see there (their maps projected into ``ref``) and,
    ``conf.propagation_iterations`` times, the local planes of the pixels ``conf.propagation_offsets``
    away left, right, up and down. A new depth needs a cost of at most ``conf.propagation_max_cost``.

    This is what PatchMatch stereo's propagation does (Bleyer et al. 2011; Schönberger et al. 2016),
    for whole maps at once: a correct depth found in one view, or at one place of a surface, spreads to
    the views and places whose own sweep missed it, weak walls and grazing streets above all, and is kept
    only where the image agrees. Returns (depth, {"own" | "views" | "planes": pixels whose final depth
    is of that kind})."""
    sw = Sweep(ref, ref_gray, sources, conf)
    own = np.isfinite(depth) & (depth > 0)
    best_w = np.where(own, 1.0 / np.where(own, depth, 1.0), 0).astype(np.float32)
    # the first pass accepted these at its own (integer-step) cost: they stay unless beaten
    best_c = np.where(own, np.minimum(sw.cost(best_w), conf.max_cost), np.inf).astype(np.float32)
    kind = np.where(own, 0, -1).astype(np.int8)  # where each pixel's depth comes from: own, views, planes

    def offer(w, k):
        c = sw.cost(w)
        better = (w > 0) & (c < best_c) & (c <= conf.propagation_max_cost)
        best_w[better], best_c[better], kind[better] = w[better], c[better], k

    for s, D in neighbours:
        offer(splat_inverse_depth(ref, s, D), 1)
    for _ in range(conf.propagation_iterations):
        current = best_w.copy()
        for d in conf.propagation_offsets:
            for dx, dy in ((d, 0), (-d, 0), (0, d), (0, -d)):
                offer(plane_hypothesis(current, dx, dy), 2)
    with np.errstate(divide="ignore"):
        out = np.where(best_w > 0, 1.0 / best_w, np.nan).astype(np.float32)
    won = {k: int(np.sum(kind == i)) for i, k in enumerate(("own", "views", "planes"))}
    return out, won
