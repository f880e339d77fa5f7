"""Matching costs and their aggregation: windowed normalised cross-correlation, semi-global
aggregation (Hirschmüller's SGM) over a cost volume, and winner-take-all with a parabola fit.

A cost volume has shape (D, H, W): cost of hypothesis d (a disparity, or a plane of a plane sweep) at
each pixel, lower is better; NCC costs are 1 − NCC in [0, 2]. Everything is NumPy/OpenCV on float32."""

from __future__ import annotations

import cv2
import numpy as np

INVALID_COST = 1.0  # 1 − NCC of uncorrelated patches: neither good nor bad
# a window pair whose product of standard deviations (intensities 0..1) is at most this is flat and has
# no NCC: 1e-6 is about 0.25 grey levels, so weakly textured walls still match (1e-4, 2.5 grey levels, did not)
NCC_EPS = 1e-6


class NCC:
    """Windowed NCC of a reference image against warped source images; the reference's window means
    and variances are computed once."""

    def __init__(self, ref: np.ndarray, window: int = 7, eps: float = NCC_EPS):
        self.k = (window, window)
        self.ref = ref.astype(np.float32)
        self.eps = eps
        self.mu = cv2.boxFilter(self.ref, -1, self.k)
        self.var = np.maximum(cv2.boxFilter(self.ref * self.ref, -1, self.k) - self.mu * self.mu, 0)
        self._box = np.ones(self.k, np.uint8)

    def cost(self, src: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """1 − NCC per pixel of the source image ``src`` warped into the reference; pixels whose window
        is flat, or whose source sample is invalid, get INVALID_COST."""
        s = src if src.dtype == np.float32 else src.astype(np.float32)
        mu_s = cv2.boxFilter(s, -1, self.k)
        var_s = cv2.boxFilter(s * s, -1, self.k)
        cov = cv2.boxFilter(self.ref * s, -1, self.k)
        # in place from here: this runs for every hypothesis and source
        cov -= self.mu * mu_s
        mu_s *= mu_s
        var_s -= mu_s
        np.maximum(var_s, 0, out=var_s)
        var_s *= self.var
        den = np.sqrt(var_s, out=var_s)
        flat = den <= self.eps
        np.maximum(den, self.eps, out=den)
        cov /= den
        c = np.subtract(np.float32(1.0), cov, out=cov)
        np.copyto(c, INVALID_COST, where=flat)
        if valid is not None:
            # a window that reaches outside the source image is not trusted
            inside = cv2.erode(np.ascontiguousarray(valid, np.uint8), self._box)
            np.copyto(c, INVALID_COST, where=inside == 0)
        return np.clip(c, 0.0, 2.0, out=c)


class Census:
    """Census transform cost: the fraction of differing bits between the (2r+1)² − 1 neighbour-vs-centre
    comparisons of the reference and of the warped source (Zabih & Woodfill). Robust to gain, bias and
    noise; with SGM the classic dense matcher. Codes are stored as two uint32 halves so that OpenCV can
    warp them (nearest neighbour)."""

    def __init__(self, ref: np.ndarray, radius: int = 3):
        self.r = radius
        self.code = census_code(ref.astype(np.float32), radius)
        self.nbits = (2 * radius + 1) ** 2 - 1

    def cost(self, src_code: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        c = np.bitwise_count(self.code ^ src_code).sum(axis=-1, dtype=np.uint16).astype(np.float32) / self.nbits
        if valid is not None:
            c[~valid] = 0.5
        return c


def census_code(img: np.ndarray, radius: int = 3) -> np.ndarray:
    """(H, W, 2) uint32 census codes of a grayscale image (edge-replicated border)."""
    H, W = img.shape
    pad = np.pad(img, radius, mode="edge")
    code = np.zeros((H, W, 2), np.uint32)
    k = 0
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            if dy == 0 and dx == 0:
                continue
            bit = (pad[radius + dy : radius + dy + H, radius + dx : radius + dx + W] < img).astype(np.uint32)
            code[:, :, k // 32] |= bit << np.uint32(k % 32)
            k += 1
    return code


def sgm(cost: np.ndarray, p1: float, p2: float, paths: int = 8) -> np.ndarray:
    """Semi-global aggregation of a (D, H, W) cost volume along 4 or 8 straight paths: the sum over
    paths of L_r(p, d) = C(p, d) + min(L_r(p−r, d), L_r(p−r, d±1) + P1, min_k L_r(p−r, k) + P2) − min_k L_r(p−r, k)."""
    C = np.ascontiguousarray(np.moveaxis(cost, 0, -1), dtype=np.float32)  # (H, W, D)
    H, W, D = C.shape
    total = np.zeros_like(C)
    dirs = [(0, 1), (0, -1), (1, 0), (-1, 0)]
    if paths == 8:
        dirs += [(1, 1), (1, -1), (-1, 1), (-1, -1)]
    for dy, dx in dirs:
        total += _path(C, dy, dx, p1, p2)
    return np.moveaxis(total, -1, 0)


def _path(C, dy, dx, p1, p2):
    H, W, D = C.shape
    L = np.empty_like(C)
    if dy == 0:  # horizontal: march over columns
        prev = None
        for x in range(W) if dx > 0 else range(W - 1, -1, -1):
            L[:, x, :] = C[:, x, :] if prev is None else _step(C[:, x, :], prev, p1, p2)
            prev = L[:, x, :]
        return L
    prev = None
    for y in range(H) if dy > 0 else range(H - 1, -1, -1):
        cur = C[y]
        if prev is None:
            L[y] = cur
        else:
            p_prev = prev
            if dx != 0:
                # diagonal: the predecessor of pixel x is x − dx on the previous row (edge pixels restart)
                p_prev = np.empty_like(prev)
                if dx > 0:
                    p_prev[1:], p_prev[0] = prev[:-1], cur[0]
                else:
                    p_prev[:-1], p_prev[-1] = prev[1:], cur[-1]
            L[y] = _step(cur, p_prev, p1, p2)
        prev = L[y]
    return L


def _step(cur, prev, p1, p2):
    m = prev.min(axis=1, keepdims=True)
    best = np.minimum(prev, m + p2)
    best[:, 1:] = np.minimum(best[:, 1:], prev[:, :-1] + p1)
    best[:, :-1] = np.minimum(best[:, :-1], prev[:, 1:] + p1)
    return cur + best - m


def winner_take_all(cost: np.ndarray, uniqueness: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(index with sub-sample parabola refinement, minimum cost, mask of unique minima) of a (D, H, W)
    volume. With ``uniqueness`` > 0 a minimum must beat every hypothesis more than one step away by that
    fraction."""
    D = cost.shape[0]
    i = np.argmin(cost, axis=0)
    c0 = np.take_along_axis(cost, i[None], 0)[0]
    im, ip = np.clip(i - 1, 0, D - 1), np.clip(i + 1, 0, D - 1)
    cm = np.take_along_axis(cost, im[None], 0)[0]
    cp = np.take_along_axis(cost, ip[None], 0)[0]
    den = cm - 2 * c0 + cp
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where((den > 1e-9) & (i > 0) & (i < D - 1), 0.5 * (cm - cp) / den, 0.0)
    sub = i + np.clip(off, -0.5, 0.5)
    ok = np.ones(i.shape, bool)
    if uniqueness > 0:
        far = cost.copy()
        for k in (-1, 0, 1):
            np.put_along_axis(far, np.clip(i + k, 0, D - 1)[None], np.inf, 0)
        ok = far.min(axis=0) * (1 - uniqueness) > c0
    return sub.astype(np.float32), c0, ok


def disparity_two_view(
    left: np.ndarray,
    right: np.ndarray,
    max_disp: int,
    min_disp: int = 0,
    cost: str = "census",
    window: int = 7,
    p1: float = 0.1,
    p2: float = 1.0,
    paths: int = 8,
    uniqueness: float = 0.05,
    lr_max_diff: float = 1.0,
) -> np.ndarray:
    """Disparity of a rectified pair (left reference, grayscale or RGB) with the same costs and
    aggregation as the multi-view case; NaN where the left-right check or uniqueness fails."""
    gl = _gray(left)
    gr = _gray(right)
    H, W = gl.shape
    if cost == "census":
        m = Census(gl, window // 2)
        src = census_code(gr, window // 2)
    else:
        m = NCC(gl, window)
        src = gr
    disps = np.arange(min_disp, max_disp)
    vol = np.empty((len(disps), H, W), np.float32)
    for j, d in enumerate(disps):
        shifted = np.zeros_like(src)
        valid = np.zeros(gr.shape, bool)
        if d < W:
            shifted[:, d:] = src[:, : W - d]
            valid[:, d:] = True
        vol[j] = m.cost(shifted, valid)
    agg = sgm(vol, p1, p2, paths)
    sub, _, unique = winner_take_all(agg, uniqueness)
    disp = sub + min_disp
    # right-image disparities from the same volume: pixel x of the right image matches x + d on the left
    right = np.full_like(agg, np.inf)
    for j, d in enumerate(disps):
        if d < W:
            right[j, :, : W - d] = agg[j, :, d:]
    dr = (np.argmin(right, axis=0) + min_disp).astype(np.float32)
    xs = np.round(np.arange(W)[None, :] - disp).astype(int)
    back = np.take_along_axis(dr, np.clip(xs, 0, W - 1), axis=1)
    ok = unique & (np.abs(back - disp) <= lr_max_diff) & (xs >= 0)
    out = np.where(ok, disp, np.nan).astype(np.float32)
    return _speckle(out)


def _speckle(disp: np.ndarray, max_size: int = 100, max_diff: float = 2.0) -> np.ndarray:
    """Remove small isolated regions (OpenCV's speckle filter on a fixed-point copy)."""
    fixed = np.where(np.isfinite(disp), disp * 16, -16).astype(np.int16)
    cv2.filterSpeckles(fixed, -16, max_size, int(max_diff * 16))
    return np.where(fixed < 0, np.nan, disp).astype(np.float32)


def _gray(img: np.ndarray) -> np.ndarray:
    img = np.asarray(img)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    img = img.astype(np.float32)
    return img / 255.0 if img.max() > 1.5 else img
