"""Plane-sweep depth maps on the CPU, coarse to fine.

Hypotheses are inverse depths. For each, every source view is sampled at the pixels the hypothesis
projects to (OpenCV remap), a census matching cost is computed against the reference, and the best k
sources count at each pixel (robust to occlusion). A coarse sweep of fronto-parallel planes over the
whole depth range, aggregated semi-globally (SGM) over the planes, gives each pixel an inverse depth; a
fine sweep around it (per-pixel hypotheses, again with SGM) refines it, then a parabola fit gives the
sub-step value. Pixels with a high matching cost, or whose fine minimum is at the edge of its search
window, are rejected."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from . import stereo
from .workspace import View


@dataclass(frozen=True)
class StereoConf:
    coarse_planes: int = 128
    fine_steps: int = 8         # hypotheses on each side of the coarse estimate
    fine_span: float = 2.0      # the fine window covers ± this many coarse plane steps
    census_radius: int = 3
    cost: str = "ncc"           # ncc | census | both (the mean of the two)
    ncc_window: int = 7
    best_k: int = 2             # sources that count at each pixel and hypothesis (the best ones)
    p1: float = 0.1             # SGM penalties (census cost is a fraction of bits, 0..1)
    p2: float = 1.0
    paths: int = 4
    max_cost: float = 0.3       # reject pixels whose best-k census cost is higher

    @classmethod
    def from_conf(cls, conf: dict) -> "StereoConf":
        return cls(**{k: conf[k] for k in cls.__dataclass_fields__ if k in conf})


class Sweep:
    """The reference view and its sources, prepared once: the cost's reference statistics or census
    codes, per-pixel rays."""

    def __init__(self, ref: View, ref_gray: np.ndarray, sources: list[tuple[View, np.ndarray]], conf: StereoConf):
        self.ref, self.conf = ref, conf
        self.H, self.W = ref_gray.shape
        self.use_census, self.use_ncc = conf.cost in ("census", "both"), conf.cost in ("ncc", "both")
        # only the cost in use is prepared (census codes of every source are the expensive part)
        self.census = stereo.Census(ref_gray, conf.census_radius) if self.use_census else None
        self.ncc = stereo.NCC(ref_gray, conf.ncc_window) if self.use_ncc else None
        u, v = np.meshgrid(np.arange(self.W) + 0.5, np.arange(self.H) + 0.5)
        pix = np.stack([u, v, np.ones_like(u)], 0).reshape(3, -1)  # COLMAP pixel coordinates
        self.src = []
        for sv, g in sources:
            R = sv.R @ ref.R.T
            t = sv.t - R @ ref.t
            a = (sv.K @ R @ np.linalg.inv(ref.K) @ pix).astype(np.float32)  # x_s ∝ a + w·b, w = 1/depth
            b = (sv.K @ t).astype(np.float32)
            code = (stereo.census_code(g, conf.census_radius).view(np.uint16).reshape(g.shape[0], g.shape[1], 4)
                    if self.use_census else None)
            self.src.append((a, b, code, g.astype(np.float32), g.shape))
        self.k = min(conf.best_k, len(self.src))

    def cost(self, w: np.ndarray) -> np.ndarray:
        """Best-k matching cost of the inverse depth ``w`` (scalar, or H×W per pixel)."""
        H, W = self.H, self.W
        w = np.broadcast_to(np.asarray(w, np.float32), (H, W)).reshape(-1)
        per = np.empty((len(self.src), H, W), np.float32)
        use_census, use_ncc = self.use_census, self.use_ncc
        for s, (a, b, code, gray, (h, wd)) in enumerate(self.src):
            den = a[2] + w * b[2]
            with np.errstate(divide="ignore", invalid="ignore"):
                mx = ((a[0] + w * b[0]) / den - 0.5).reshape(H, W)
                my = ((a[1] + w * b[1]) / den - 0.5).reshape(H, W)
            bad = ~(den.reshape(H, W) > 0) | ~(mx > -0.5) | ~(mx < wd - 0.5) | ~(my > -0.5) | ~(my < h - 0.5)
            mx[bad], my[bad] = -10, -10
            c = np.zeros((H, W), np.float32)
            if use_census:
                warped = cv2.remap(code, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                c += self.census.cost(np.ascontiguousarray(warped).view(np.uint32).reshape(H, W, 2))
            if use_ncc:
                warped = cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                c += 0.5 * self.ncc.cost(warped, ~bad)
            if use_census and use_ncc:
                c *= 0.5
            c[bad] = 1.0  # outside that source: worse than any match, so the best k skip it
            per[s] = c
        if self.k < len(self.src):
            return np.partition(per, self.k - 1, axis=0)[: self.k].mean(axis=0)
        return per.mean(axis=0)


def depth_map(ref: View, ref_gray: np.ndarray, sources: list[tuple[View, np.ndarray]], conf: StereoConf = StereoConf()):
    """(depth, cost) of ``ref`` (H×W float32, NaN where rejected) from its source views ((View, gray)).
    Needs ``ref.depth_range``."""
    z0, z1 = ref.depth_range
    sw = Sweep(ref, ref_gray, sources, conf)
    H, W = sw.H, sw.W
    inv = np.linspace(1.0 / z1, 1.0 / z0, conf.coarse_planes).astype(np.float32)  # far to near
    vol = np.stack([sw.cost(w) for w in inv])
    sub, _, _ = stereo.winner_take_all(stereo.sgm(vol, conf.p1, conf.p2, conf.paths))
    w0 = np.interp(sub, np.arange(conf.coarse_planes), inv).astype(np.float32)
    # fine: per-pixel hypotheses around the coarse estimate
    step = (inv[1] - inv[0]) * conf.fine_span / conf.fine_steps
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
