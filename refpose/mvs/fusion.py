"""Geometric consistency across depth maps and fusion into a coloured point cloud with normals."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .workspace import View


@dataclass(frozen=True)
class FusionConf:
    min_consistent: int = 1        # source views that must agree with a pixel's depth
    max_reproj_px: float = 1.0     # forward-backward reprojection error
    max_rel_depth: float = 0.003   # relative depth difference
    voxel: float = 0.03            # metres: the fused cloud's resolution
    stride: int = 1                # use every stride-th pixel of each depth map

    @classmethod
    def from_conf(cls, conf: dict) -> "FusionConf":
        return cls(**{k: conf[k] for k in cls.__dataclass_fields__ if k in conf})


def backproject(v: View, depth: np.ndarray, stride: int = 1):
    """(pixels (N, 2) COLMAP convention, camera-frame points (N, 3)) of the valid pixels of ``depth``."""
    H, W = depth.shape
    ys, xs = np.mgrid[0:H:stride, 0:W:stride]
    d = depth[ys, xs]
    ok = np.isfinite(d) & (d > 0)
    uv = np.stack([xs[ok] + 0.5, ys[ok] + 0.5], 1).astype(np.float64)
    rays = np.concatenate([uv, np.ones((len(uv), 1))], 1) @ np.linalg.inv(v.K).T
    return uv, rays * d[ok][:, None]


def _project(v: View, Xw: np.ndarray):
    Xc = Xw @ v.R.T + v.t
    z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        p = Xc @ v.K.T
        uv = p[:, :2] / p[:, 2:3]
    return uv, z


def normals_from_depth(v: View, depth: np.ndarray) -> np.ndarray:
    """World-frame normals (H, W, 3) from differences of the depth map's 3D points, oriented towards
    the camera (NaN on the border and where a neighbour is missing)."""
    H, W = depth.shape
    u, w = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    rays = np.stack([u, w, np.ones_like(u)], -1) @ np.linalg.inv(v.K).T
    P = rays * depth[..., None]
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
    return n @ v.R  # camera → world (Rᵀ n)


def fuse_view(v: View, depth: np.ndarray, rgb: np.ndarray, others: dict[str, tuple[View, np.ndarray]], conf: FusionConf):
    """Points of ``v``'s depth map that ``conf.min_consistent`` of its source views confirm (depth and
    reprojection agree), each averaged with its confirmations: (points (N, 3), colours (N, 3) in 0..1,
    normals (N, 3)), world frame."""
    uv, Xc = backproject(v, depth, conf.stride)
    if len(uv) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3))
    Xw = (Xc - v.t) @ v.R  # camera → world
    count = np.zeros(len(Xw), int)
    acc = Xw.copy()
    for name in v.sources:
        if name not in others:
            continue
        s, Ds = others[name]
        p, z = _project(s, Xw)
        ix = np.floor(p[:, 0]).astype(int)
        iy = np.floor(p[:, 1]).astype(int)
        inside = (z > 0) & (ix >= 0) & (iy >= 0) & (ix < Ds.shape[1]) & (iy < Ds.shape[0])
        ds = np.full(len(Xw), np.nan)
        ds[inside] = Ds[iy[inside], ix[inside]]
        good = np.isfinite(ds)
        with np.errstate(invalid="ignore", divide="ignore"):
            rel = np.abs(z - ds) / ds
        # back-project the source's depth at that pixel and reproject into v
        pix = np.stack([ix + 0.5, iy + 0.5, np.ones(len(ix))], 1)
        Xs_c = (pix @ np.linalg.inv(s.K).T) * np.nan_to_num(ds)[:, None]
        Xs_w = (Xs_c - s.t) @ s.R
        back, _ = _project(v, Xs_w)
        err = np.linalg.norm(back - uv, axis=1)
        ok = good & (rel < conf.max_rel_depth) & (err < conf.max_reproj_px)
        count += ok
        acc[ok] += Xs_w[ok]
    keep = count >= conf.min_consistent
    pts = acc[keep] / (count[keep] + 1)[:, None]
    px = (uv[keep] - 0.5).astype(int)
    cols = rgb[px[:, 1], px[:, 0]].astype(np.float64) / 255.0
    nrm = normals_from_depth(v, depth)[px[:, 1], px[:, 0]]
    return pts, cols, nrm
