"""Geometric consistency across depth maps and fusion into a coloured point cloud with normals."""

from __future__ import annotations

import numpy as np

from ..cameras import COLMAP_FROM_OPENCV, pinhole_rays, sample_inverse_depth
from ..poses import directions_to_world, to_camera, to_world
from .conf import FusionConf
from .workspace import View


def backproject(v: View, depth: np.ndarray, stride: int = 1):
    """(pixels (N, 2) COLMAP convention, camera-frame points (N, 3)) of the valid pixels of ``depth``."""
    H, W = depth.shape
    ys, xs = np.mgrid[0:H:stride, 0:W:stride]
    d = depth[ys, xs]
    ok = np.isfinite(d) & (d > 0)
    uv = np.stack([xs[ok] + COLMAP_FROM_OPENCV, ys[ok] + COLMAP_FROM_OPENCV], 1).astype(np.float64)
    return uv, pinhole_rays(v.K, uv) * d[ok][:, None]


def _project(v: View, Xw: np.ndarray):
    Xc = to_camera(Xw, v.R, v.t)
    z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        p = Xc @ v.K.T
        uv = p[:, :2] / p[:, 2:3]
    return uv, z


def sample_depth(D: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Depths of the map ``D`` at the COLMAP pixel positions ``p`` (N, 2): (the nearest pixel's, the
    bilinear interpolation in inverse depth of the four neighbours, NaN unless all four are valid); NaN
    outside the map. Interpolating matters on surfaces seen at a grazing angle, where the depth changes
    by more than the consistency tolerance from one pixel to the next; the nearest pixel matters at
    depth edges, where interpolation mixes two surfaces."""
    H, W = D.shape
    near = np.full(len(p), np.nan)
    with np.errstate(invalid="ignore"):
        x, y = p[:, 0] - COLMAP_FROM_OPENCV, p[:, 1] - COLMAP_FROM_OPENCV
        inside = (x > -0.5) & (y > -0.5) & (x < W - 0.5) & (y < H - 0.5)
    near[inside] = D[np.clip(np.round(y[inside]).astype(int), 0, H - 1), np.clip(np.round(x[inside]).astype(int), 0, W - 1)]
    bil = np.where(inside, sample_inverse_depth(D, np.stack([x, y], 1))[0], np.nan)
    return near, bil


def _row_fill(inv: np.ndarray, max_span: int) -> np.ndarray:
    """Each missing pixel's value interpolated linearly along its row between the nearest valid pixels to
    its left and right, where both exist at most ``max_span`` pixels apart; NaN elsewhere (and at valid pixels)."""
    H, W = inv.shape
    valid = np.isfinite(inv)
    col = np.broadcast_to(np.arange(W), (H, W))
    left = np.maximum.accumulate(np.where(valid, col, -1), axis=1)
    right = np.minimum.accumulate(np.where(valid, col, W)[:, ::-1], axis=1)[:, ::-1]
    ok = ~valid & (left >= 0) & (right < W) & (right - left <= max_span)
    rows = np.arange(H)[:, None]
    a, b = inv[rows, np.clip(left, 0, W - 1)], inv[rows, np.clip(right, 0, W - 1)]
    with np.errstate(invalid="ignore", divide="ignore"):
        w = (col - left) / (right - left)
    return np.where(ok, a + (b - a) * w, np.nan)


def fill_planar_holes(depth: np.ndarray, max_span_px: int, max_rel_diff: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """(depth map with holes filled, mask of the filled pixels) where a plane explains a hole: the inverse
    depth of a plane is affine in the image coordinates, so along a row (or a column) it is the linear
    interpolation of the valid pixels that bracket the hole. A missing pixel is filled where the interpolation
    along its row and the one along its column both exist (brackets at most ``max_span_px`` apart) and agree
    within ``max_rel_diff``: a weakly textured wall between its windows and edges, a plain stretch of road.
    Across a depth edge, or where the hole reaches the border (the sky above the roofs), the two disagree or
    one is missing, and the pixel stays empty. The fusion's multi-view test then has to confirm each fill."""
    valid = np.isfinite(depth) & (depth > 0)
    with np.errstate(divide="ignore"):
        inv = np.where(valid, 1.0 / np.where(valid, depth, 1.0), np.nan)
    h = _row_fill(inv, max_span_px)
    v = _row_fill(inv.T, max_span_px).T
    with np.errstate(invalid="ignore"):
        agree = np.isfinite(h) & np.isfinite(v) & (np.abs(h - v) <= max_rel_diff * np.minimum(h, v)) & (h > 0) & (v > 0)
    out = depth.copy()
    out[agree] = 2.0 / (h[agree] + v[agree])
    return out, agree


def normals_from_depth(v: View, depth: np.ndarray) -> np.ndarray:
    """World-frame normals (H, W, 3) from differences of the depth map's 3D points, oriented towards
    the camera (NaN on the border and where a neighbour is missing)."""
    H, W = depth.shape
    u, w = np.meshgrid(np.arange(W) + COLMAP_FROM_OPENCV, np.arange(H) + COLMAP_FROM_OPENCV)
    P = pinhole_rays(v.K, np.stack([u, w], -1)) * depth[..., None]
    dx = np.full_like(P, np.nan)
    dy = np.full_like(P, np.nan)
    # the one-sided difference with the smaller depth change: no normal bends across a depth edge
    fx, bx = P[:, 2:] - P[:, 1:-1], P[:, 1:-1] - P[:, :-2]
    dx[:, 1:-1] = np.where((np.abs(fx[..., 2]) < np.abs(bx[..., 2]))[..., None], fx, bx)
    fy, by = P[2:] - P[1:-1], P[1:-1] - P[:-2]
    dy[1:-1] = np.where((np.abs(fy[..., 2]) < np.abs(by[..., 2]))[..., None], fy, by)
    n = np.cross(dx, dy)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    flip = np.sum(n * P, axis=-1) > 0  # must face the camera (at the origin)
    n[flip] *= -1
    return directions_to_world(n, v.R)


def fuse_view(
    v: View,
    depth: np.ndarray,
    rgb: np.ndarray,
    others: dict[str, tuple[View, np.ndarray]],
    conf: FusionConf,
    normals: dict[str, np.ndarray] | None = None,
    filled: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
    pixels: np.ndarray | None = None,
    return_kept: bool = False,
):
    """Points of ``v``'s depth map that ``conf.min_consistent`` of its source views confirm (depth and
    reprojection agree), each averaged with its confirmations: (points (N, 3), colours (N, 3) in 0..1,
    normals (N, 3)), world frame. With ``conf.max_grazing_gain`` > 1 the tolerances grow by 1 / cos θ, up
    to that gain, where θ is the incidence of the confirming view's ray on the surface (the normal from
    ``v``'s depth map): there a depth error δ along the normal is a depth error δ / cos θ, and a street
    seen from eye height at 10 m changes depth by more than 1 % from one pixel to the next. The gain
    applies only where the confirming view's own map has a surface normal within
    ``conf.grazing_max_normal_deg`` of the point's there (COLMAP's fusion compares normals too): a wrong
    depth has a noisy normal, often a grazing one, and two views rarely agree on it. ``normals``
    ({name: H×W×3 world normals}) are the views' normal maps when the caller has them (else computed).

    ``filled`` ({name: (depth map with fills, mask of the filled pixels)}, :func:`fill_planar_holes`):
    ``v``'s fills become points too, and each needs ``conf.fill_min_consistent`` confirmations, from the
    other views' stereo or filled depths (the maps of ``filled``), and only their stereo depths see
    through it. The stereo depths (``depth``, ``others``) are confirmed by stereo depths alone, as without
    fills, so they give the same points either way. ``pixels`` (H×W mask): fuse only these pixels of
    ``v``; ``return_kept``: also return the mask of the pixels that became points."""
    normals = {} if normals is None else normals
    filled = {} if filled is None else filled
    if v.name in filled:
        depth_all, fill_mask = filled[v.name]
    else:
        depth_all, fill_mask = depth, None
    if pixels is not None:
        depth_all = np.where(pixels, depth_all, np.nan)
    uv, Xc = backproject(v, depth_all, conf.stride)
    kept = np.zeros(depth.shape, bool)
    if len(uv) == 0:
        empty = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)))
        return (*empty, kept) if return_kept else empty
    Xw = to_world(Xc, v.R, v.t)
    px = (uv - COLMAP_FROM_OPENCV).astype(int)
    mine = fill_mask[px[:, 1], px[:, 0]] if fill_mask is not None else np.zeros(len(Xw), bool)
    gain = conf.max_grazing_gain > 1
    if v.name in normals:
        normal = normals[v.name][px[:, 1], px[:, 0]].astype(np.float64)
    else:
        nmap = normals_from_depth(v, depth)
        if gain:  # other views' points will need it as a confirming view's normal map
            normals[v.name] = nmap.astype(np.float32)
        normal = nmap[px[:, 1], px[:, 0]]
    if mine.any():  # a filled depth's normal from the filled map (the stereo map has none there)
        normal[mine] = normals_from_depth(v, depth_all)[px[mine, 1], px[mine, 0]]
    count = np.zeros(len(Xw), int)
    violations = np.zeros(len(Xw), int)
    acc = Xw.copy()
    for name in v.sources:
        if name not in others:
            continue
        s, Ds = others[name]
        p, z = _project(s, Xw)
        tol_d, tol_px = conf.max_rel_depth, conf.max_reproj_px
        if gain:
            ray = Xw - s.center
            with np.errstate(invalid="ignore", divide="ignore"):
                g = 1.0 / (np.abs(np.sum(ray * normal, axis=1)) / np.linalg.norm(ray, axis=1))
            g = np.clip(np.nan_to_num(g, nan=1.0), 1.0, conf.max_grazing_gain)
            if name not in normals:
                normals[name] = normals_from_depth(s, Ds).astype(np.float32)
            h, w = Ds.shape
            q = np.nan_to_num(p, nan=-1.0, posinf=-1.0, neginf=-1.0)
            ns = normals[name][np.clip(q[:, 1].astype(int), 0, h - 1), np.clip(q[:, 0].astype(int), 0, w - 1)]
            with np.errstate(invalid="ignore"):
                agree = np.sum(ns * normal, axis=1) > np.cos(np.radians(conf.grazing_max_normal_deg))
            g = np.where(agree, g, 1.0)
            tol_d, tol_px = tol_d * g, tol_px * g
        pix = pinhole_rays(s.K, np.nan_to_num(p))

        def confirm(D):
            """(confirmed, the confirming world points) by the map ``D`` of view ``s``."""
            ok = np.zeros(len(Xw), bool)
            conf_X = np.zeros_like(Xw)
            nearest, interpolated = sample_depth(D, p)
            for ds in (nearest, interpolated):  # a view confirms with either its nearest or its interpolated depth
                with np.errstate(invalid="ignore", divide="ignore"):
                    rel = np.abs(z - ds) / ds
                # back-project the source's depth at that (sub-pixel) position and reproject into v
                Xs_w = to_world(pix * np.nan_to_num(ds)[:, None], s.R, s.t)
                back, _ = _project(v, Xs_w)
                err = np.linalg.norm(back - uv, axis=1)
                new = ~ok & np.isfinite(ds) & (z > 0) & (rel < tol_d) & (err < tol_px)
                conf_X[new] = Xs_w[new]
                ok |= new
            return ok, conf_X, nearest

        ok, conf_X, nearest = confirm(Ds)
        if mine.any():  # the fills: confirmed by the source's map with its fills, seen through by its stereo depths
            F, F_mask = filled.get(name, (Ds, None))
            ok_f, conf_f, near_f = confirm(F)
            if F_mask is not None:
                h, w = F.shape
                q = np.round(np.nan_to_num(p, nan=-1.0, posinf=-1.0, neginf=-1.0) - COLMAP_FROM_OPENCV).astype(int)
                near_f[F_mask[np.clip(q[:, 1], 0, h - 1), np.clip(q[:, 0], 0, w - 1)]] = np.nan
            ok, conf_X = np.where(mine, ok_f, ok), np.where(mine[:, None], conf_f, conf_X)
            nearest = np.where(mine, near_f, nearest)
        count += ok
        acc[ok] += conf_X[ok]
        # free-space violation: that view sees a surface well behind the point, so it sees through it
        with np.errstate(invalid="ignore"):
            violations += ~ok & (z > 0) & (nearest > z * (1 + conf.free_space_margin))
    need = np.where(mine, conf.fill_min_consistent, conf.min_consistent)
    keep = (count >= need) & (violations <= conf.max_violations_ratio * count)
    pts = acc[keep] / (count[keep] + 1)[:, None]
    px = px[keep]
    cols = rgb[px[:, 1], px[:, 0]].astype(np.float64) / 255.0
    if return_kept:
        kept[px[:, 1], px[:, 0]] = True
        return pts, cols, normal[keep], kept
    return pts, cols, normal[keep]
