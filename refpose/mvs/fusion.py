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
    ({name: H×W×3 world normals}) are the views' normal maps when the caller has them (else computed)."""
    normals = {} if normals is None else normals
    uv, Xc = backproject(v, depth, conf.stride)
    if len(uv) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3))
    Xw = to_world(Xc, v.R, v.t)
    px = (uv - COLMAP_FROM_OPENCV).astype(int)
    gain = conf.max_grazing_gain > 1
    if v.name in normals:
        normal = normals[v.name][px[:, 1], px[:, 0]].astype(np.float64)
    else:
        nmap = normals_from_depth(v, depth)
        if gain:  # other views' points will need it as a confirming view's normal map
            normals[v.name] = nmap.astype(np.float32)
        normal = nmap[px[:, 1], px[:, 0]]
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
        ok = np.zeros(len(Xw), bool)
        conf_X = np.zeros_like(Xw)
        nearest, interpolated = sample_depth(Ds, p)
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
        count += ok
        acc[ok] += conf_X[ok]
        # free-space violation: that view sees a surface well behind the point, so it sees through it
        with np.errstate(invalid="ignore"):
            violations += ~ok & (z > 0) & (nearest > z * (1 + conf.free_space_margin))
    keep = (count >= conf.min_consistent) & (violations <= conf.max_violations_ratio * count)
    pts = acc[keep] / (count[keep] + 1)[:, None]
    px = px[keep]
    cols = rgb[px[:, 1], px[:, 0]].astype(np.float64) / 255.0
    return pts, cols, normal[keep]
