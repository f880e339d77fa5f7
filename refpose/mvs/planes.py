"""Planar fill of the fused cloud: the holes of the scene's large planes (weakly textured walls, the
street) filled with points on the plane, kept only where the views' confirmed depths allow a surface
there — a planar prior in the spirit of ACMP (Xu & Tao, AAAI 2020), applied to the fused cloud instead of
inside PatchMatch.

Stereo finds no depth on a wall whose texture is below the sensor's noise, so fusion leaves holes there,
and screened Poisson bridges only small ones (the trimming cuts the rest). But the wall's edges, windows
and signs give fused points on its plane. Here:

1. **Planes.** The scene's dominant orientations (:func:`refpose.mvs.workspace.plane_directions`: the
   up direction and the main facade normals); along each, the peaks of the histogram of the offsets
   ``n·X`` of the points whose normal agrees (``plane_normal_deg``) are plane candidates. Each
   candidate's points are split into connected parts on a 0.2 m grid in the plane (the facades of
   different buildings share an offset), and each part of at least ``plane_min_points`` points gets its
   own least-squares plane, refitted on the free points within ``plane_distance_m`` of it and within the
   part's box grown by ``plane_close_m``, until it takes no more (a 1° tilt is 17 cm over 10 m: the
   orientation from the histogram alone is not enough; the box keeps the facades of other buildings
   out). A point belongs to the first plane that takes it.
2. **Region.** A part's points are rasterised in the plane at the fusion's voxel size; the occupancy,
   closed by ``plane_close_m`` and with its enclosed holes filled, is the plane's region; its cells
   farther than one cell from any point are the candidates.
3. **Check.** A candidate is kept where at least ``plane_min_views`` views see it (in the image, in front
   of the camera, not behind a confirmed surface) and at most ``plane_max_violations`` of them see
   *through* it: a confirmed point behind it on the view's ray, by more than ``plane_tolerance``
   (relative depth). The confirmed depths are the fused points themselves, splatted into each view at a
   quarter of its resolution (nearest point per pixel): the raw depth maps hold wrong depths on exactly
   the walls to be filled, and they would veto them. But a candidate also needs ``plane_min_support``
   views whose own depth map has a depth within ``plane_tolerance`` of it: stereo finds some depths on a
   weak wall, right or wrong, and none in the empty space between two buildings whose facades line up.
4. **Image gates** (both off by default). ``plane_max_texture``: the views must see a flat image there
   (the median over them of the 7×7 grey-level std) — stereo misses flat walls, while a textured hole is
   more likely open space or a surface off the plane. ``plane_max_colour_spread``: the views must agree on
   the colour there (the robust spread across them of the 7×7 mean colour's chromaticity, which exposure
   does not change) — a point on the true surface looks the same from every view, one in front of or
   behind it projects onto different things.

The kept points take the colour of the nearest fused point and the plane's normal, oriented as its own
points'. They are added to the fused cloud before Poisson; ``fusion_report.json`` (``plane_fill``) lists
each plane with its points, candidates and added points. Off by default (``mvs.plane_fill``): on synthtown
it raised the mesh's completeness and lowered the refinement's accuracy (docs/mvs.md).
"""

from __future__ import annotations

import logging
import time

import numpy as np

from .conf import PlaneConf

log = logging.getLogger(__name__)

PART_CELL_M = 0.2  # the grid on which a plane's points are split into connected parts
SPLAT = 4  # the fused points are splatted into each view at 1/SPLAT of its resolution
TEXTURE_WINDOW = 7  # pixels: the window of the image texture that plane_max_texture bounds (the stereo's NCC window)


def texture_map(gray: np.ndarray, window: int = TEXTURE_WINDOW) -> np.ndarray:
    """The standard deviation of the grey levels ``gray`` (H×W, 0..1) in a ``window`` × ``window`` window
    around each pixel, in grey levels (0..255), float32."""
    import cv2

    g = gray.astype(np.float32) * 255.0
    k = (window, window)
    mu = cv2.boxFilter(g, -1, k)
    return np.sqrt(np.maximum(cv2.boxFilter(g * g, -1, k) - mu * mu, 0))


def chromaticity_map(rgb: np.ndarray, window: int = TEXTURE_WINDOW) -> np.ndarray:
    """The chromaticity (r, g) / (r + g + b) of the mean colour in a ``window`` × ``window`` window around each
    pixel of ``rgb`` (H×W×3), H×W×2 float32. It does not change with the exposure: a gain on linear light
    is a gain on the gamma-encoded values too, and the ratios cancel it."""
    import cv2

    m = cv2.blur(rgb.astype(np.float32), (window, window))
    return (m[..., :2] / (m.sum(2, keepdims=True) + 1e-3)).astype(np.float32)


def colour_spread(X: np.ndarray, views: dict, confirmed: dict, chroma: dict, tolerance: float, chunk: int = 20_000) -> np.ndarray:
    """The spread of the colour in which the views see each point of ``X``: over the views that see it (in
    the image, not behind a ``confirmed`` depth by more than ``tolerance``), the robust standard deviation
    (1.4826 × the median absolute deviation) of its chromaticity (``chroma``: {name:
    :func:`chromaticity_map`}), the larger of the two channels, × 255; NaN where fewer than two views see it.
    A surface there looks the same from every view; the sky, or what lies behind a gap, does not."""
    from .fusion import _project, sample_depth

    names = list(confirmed)
    out = np.full(len(X), np.nan)
    for a in range(0, len(X), chunk):
        Y = X[a : a + chunk]
        c = np.full((len(Y), len(names), 2), np.nan, np.float32)
        for j, name in enumerate(names):
            uv, z = _project(views[name], Y)
            D = confirmed[name]
            H, W = D.shape
            inside = np.flatnonzero((z > 0.1) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < W) & (uv[:, 1] < H))
            if not len(inside):
                continue
            d, _ = sample_depth(D, uv[inside])
            with np.errstate(invalid="ignore"):
                inside = inside[~(d < z[inside] * (1 - tolerance))]
            for k in range(2):
                c[inside, j, k], _ = sample_depth(chroma[name][..., k], uv[inside])
        enough = np.isfinite(c[..., 0]).sum(1) >= 2
        if enough.any():
            ce = c[enough]
            mad = np.nanmedian(np.abs(ce - np.nanmedian(ce, axis=1, keepdims=True)), axis=1)
            out[a : a + chunk][enough] = 1.4826 * 255 * mad.max(1)
    return out


def _fit(Q: np.ndarray) -> tuple[np.ndarray, float]:
    """The least-squares plane (unit normal n, offset d: n·X + d = 0) of the points ``Q``."""
    c = Q.mean(0)
    n = np.linalg.svd(Q - c, full_matrices=False)[2][2]
    return n, -float(n @ c)


def _basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    u = np.cross(n, [0.0, 0.0, 1.0])
    if np.linalg.norm(u) < 0.3:  # a horizontal plane
        u = np.cross(n, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def _grid(uv: np.ndarray, cell: float):
    """(cell indices (N, 2), the occupancy grid, its origin) of the in-plane coordinates ``uv``."""
    lo = uv.min(0)
    ij = np.floor((uv - lo) / cell).astype(np.int64)
    occ = np.zeros(tuple(ij.max(0) + 1), bool)
    occ[ij[:, 0], ij[:, 1]] = True
    return ij, occ, lo


def detect_planes(P: np.ndarray, N: np.ndarray, directions: np.ndarray, conf: PlaneConf) -> list:
    """[(unit normal, offset, indices of its points)] of the cloud ``P`` with normals ``N`` along the
    ``directions`` (module doc, steps 1), largest candidates first within each direction."""
    from scipy import ndimage

    cos = np.cos(np.radians(conf.plane_normal_deg))
    st = ndimage.generate_binary_structure(2, 1)
    owner = np.zeros(len(P), bool)
    out = []
    for n0 in directions:
        along = np.abs(N @ n0) > cos
        s = P[along] @ n0
        if len(s) < conf.plane_min_points:
            continue
        b = np.floor((s - s.min()) / conf.plane_distance_m).astype(np.int64)
        h = np.bincount(b).astype(float)
        pairs = h + np.r_[0.0, h[:-1]]  # two neighbouring bins: a plane's points straddle a bin edge
        seeds = []
        while True:
            i = int(np.argmax(pairs))
            if pairs[i] < conf.plane_min_points:
                break
            seeds.append(s.min() + i * conf.plane_distance_m)
            pairs[max(0, i - 3) : i + 4] = 0  # the next seed at least 3 bins away
        for off in seeds:
            idx = np.flatnonzero(~owner & along & (np.abs(P @ n0 - off) < 2 * conf.plane_distance_m))
            if len(idx) < conf.plane_min_points:
                continue
            u, v = _basis(n0)
            ij, occ, _ = _grid(np.stack([P[idx] @ u, P[idx] @ v], 1), PART_CELL_M)
            close = max(1, int(round(conf.plane_close_m / PART_CELL_M)))
            labels, n_parts = ndimage.label(ndimage.binary_closing(occ, st, iterations=close) | occ)
            part = labels[ij[:, 0], ij[:, 1]]
            for k in range(1, n_parts + 1):
                pi = idx[part == k]
                if len(pi) < conf.plane_min_points:
                    continue
                n, d = _fit(P[pi])
                near = pi
                # the free points near the first fit (within 4 plane_distance_m): a tilted wall leaves the seed's slab
                free = np.flatnonzero(~owner & along & (np.abs(P @ n + d) < 4 * conf.plane_distance_m))
                for _ in range(100):  # refit on those near the plane, within the part's box grown by plane_close_m:
                    # the box keeps the part from taking in other buildings' walls
                    lo_, hi_ = P[near].min(0) - conf.plane_close_m, P[near].max(0) + conf.plane_close_m
                    box = free[(P[free] >= lo_).all(1) & (P[free] <= hi_).all(1)]
                    grown = box[np.abs(P[box] @ n + d) < conf.plane_distance_m]
                    settled = len(grown) == len(near)
                    near = grown
                    if len(near) < conf.plane_min_points // 2:
                        break
                    n, d = _fit(P[near])
                    if settled:
                        break
                if len(near) < conf.plane_min_points // 2:
                    continue
                owner[near] = True
                out.append((n, d, near))
    return out


def splat_depths(P: np.ndarray, views: dict, shapes: dict) -> dict:
    """{view name: the depth of the nearest of the points ``P`` at each pixel, NaN where none} at 1/SPLAT
    of each view's resolution, repeated to its full size ``shapes[name]`` (H, W)."""
    P32 = P.astype(np.float32)
    out = {}
    for name, (H, W) in shapes.items():
        v = views[name]
        h, w = -(-H // SPLAT), -(-W // SPLAT)
        Xc = P32 @ v.R.T.astype(np.float32) + v.t.astype(np.float32)
        front = Xc[:, 2] > 0.1
        z = Xc[front, 2]
        p = Xc[front] @ v.K.T.astype(np.float32)
        x = np.floor(p[:, 0] / p[:, 2] / SPLAT).astype(np.int64)
        y = np.floor(p[:, 1] / p[:, 2] / SPLAT).astype(np.int64)
        ok = (x >= 0) & (y >= 0) & (x < w) & (y < h)
        zb = np.full(h * w, np.inf, np.float32)
        np.minimum.at(zb, y[ok] * w + x[ok], z[ok])
        zb[~np.isfinite(zb)] = np.nan
        out[name] = np.repeat(np.repeat(zb.reshape(h, w), SPLAT, 0), SPLAT, 1)[:H, :W]
    return out


def check_candidates(
    X: np.ndarray, n: np.ndarray, views: dict, confirmed: dict, depth: dict, conf: PlaneConf, texture: dict | None = None
) -> np.ndarray:
    """Which of the points ``X`` on the plane of normal ``n`` to keep (module doc, step 3): seen by at least
    ``plane_min_views`` views, seen through by at most ``plane_max_violations`` of them (by the
    ``confirmed`` depths), and where ``plane_min_support`` views' own depth maps (``depth``) have a depth
    within ``plane_tolerance`` of it. With ``texture`` ({name: :func:`texture_map`}) and
    ``plane_max_texture`` > 0, also where at least half of the views that see it see a flat image there
    (texture at most ``plane_max_texture``): stereo fails there, not where an occlusion or a wrong depth
    left the hole."""
    from .fusion import _project, sample_depth

    seen = np.zeros(len(X), np.int64)
    through = np.zeros(len(X), np.int64)
    support = np.zeros(len(X), np.int64)
    flat = np.zeros(len(X), np.int64)
    flat_test = texture is not None and conf.plane_max_texture > 0
    for name, D in confirmed.items():
        v = views[name]
        uv, z = _project(v, X)
        H, W = D.shape
        inside = np.flatnonzero((z > 0.1) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < W) & (uv[:, 1] < H))
        if not len(inside):
            continue
        ray = X[inside] - v.center
        inside = inside[np.abs(ray @ n) > 0.1 * np.linalg.norm(ray, axis=1)]  # not edge-on
        if not len(inside):
            continue
        d, _ = sample_depth(D, uv[inside])
        zz = z[inside]
        with np.errstate(invalid="ignore"):
            behind = d > zz * (1 + conf.plane_tolerance)
            occluded = d < zz * (1 - conf.plane_tolerance)
        seen[inside] += ~occluded
        through[inside] += behind
        if flat_test:
            tex, _ = sample_depth(texture[name], uv[inside])  # the window's texture at the nearest pixel
            with np.errstate(invalid="ignore"):
                flat[inside] += ~occluded & (tex <= conf.plane_max_texture)
        if conf.plane_min_support > 0:
            own, _ = sample_depth(depth[name], uv[inside])
            with np.errstate(invalid="ignore"):
                support[inside] += np.abs(own - zz) <= conf.plane_tolerance * zz
    keep = (seen >= conf.plane_min_views) & (through <= conf.plane_max_violations * seen) & (support >= conf.plane_min_support)
    return keep & (2 * flat >= seen) if flat_test else keep


def fill_planes(
    P, N, C, views: dict, depth: dict, directions: np.ndarray, conf: PlaneConf, cell: float, read_gray=None, read_rgb=None
):
    """(points (M, 3), normals, colours) to add to the fused cloud ``P`` (normals ``N``, colours ``C`` in
    0..1), and the report: the planes of ``directions`` filled at ``cell`` metres (module doc). ``views``:
    the workspace's views (refpose.mvs.workspace.View), ``depth`` their depth maps ({name: H×W});
    ``read_gray``: name -> the view's grey image (0..1), which ``plane_max_texture`` > 0 needs;
    ``read_rgb``: name -> its colour image (H×W×3), which ``plane_max_colour_spread`` > 0 needs."""
    from scipy import ndimage
    from scipy.spatial import cKDTree

    t0 = time.perf_counter()
    planes = detect_planes(P, N, directions, conf)
    log.info(f"plane fill: {len(planes)} planes of at least {conf.plane_min_points} points")
    if not planes:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), {"planes": [], "added_points": 0}
    confirmed = splat_depths(P, views, {name: D.shape for name, D in depth.items()})
    texture = None
    if conf.plane_max_texture > 0:
        if read_gray is None:
            raise ValueError("plane_max_texture needs the views' images (read_gray)")
        texture = {name: texture_map(read_gray(name)) for name in depth}
    chroma = None
    if conf.plane_max_colour_spread > 0:
        if read_rgb is None:
            raise ValueError("plane_max_colour_spread needs the views' images (read_rgb)")
        chroma = {name: chromaticity_map(read_rgb(name)) for name in depth}
    tree = cKDTree(P)
    st = ndimage.generate_binary_structure(2, 1)
    close = max(1, int(round(conf.plane_close_m / cell)))
    add_p, add_n, rows = [], [], []
    for j, (n, d, idx) in enumerate(planes):
        u, v = _basis(n)
        o = -d * n
        Q = P[idx] - o
        ij, occ, lo = _grid(np.stack([Q @ u, Q @ v], 1), cell)
        row = {"normal": [round(float(x), 4) for x in n], "offset_m": round(d, 3), "points": int(len(idx))}
        if occ.size > 4e7:  # a plane over 5.6 km² at 3 cm: not a wall
            rows.append({**row, "candidates": 0, "added": 0, "skipped": "larger than 4e7 cells"})
            continue
        padded = ndimage.binary_closing(np.pad(occ, close), st, iterations=close)[close:-close, close:-close]
        region = ndimage.binary_fill_holes(padded)
        cand = np.argwhere(region & ~ndimage.binary_dilation(occ, st))
        X = o + ((cand + 0.5) * cell + lo) @ np.stack([u, v])
        keep = check_candidates(X, n, views, confirmed, depth, conf, texture) if len(X) else np.zeros(0, bool)
        if chroma is not None and keep.any():
            kept = np.flatnonzero(keep)
            with np.errstate(invalid="ignore"):
                keep[
                    kept[
                        ~(colour_spread(X[kept], views, confirmed, chroma, conf.plane_tolerance) <= conf.plane_max_colour_spread)
                    ]
                ] = False
        sign = 1.0 if np.mean(N[idx] @ n) >= 0 else -1.0
        add_p.append(X[keep])
        add_n.append(np.repeat((sign * n)[None], int(keep.sum()), 0))
        rows.append({**row, "candidates": int(len(X)), "added": int(keep.sum())})
        log.info(
            f"plane {j + 1}/{len(planes)} (normal {np.round(n, 3).tolist()}, {len(idx)} points): "
            f"{int(keep.sum())} of {len(X)} candidates added"
        )
    Xa = np.concatenate(add_p) if add_p else np.zeros((0, 3))
    Na = np.concatenate(add_n) if add_n else np.zeros((0, 3))
    Ca = C[tree.query(Xa, k=1)[1]] if len(Xa) else np.zeros((0, 3))
    report = {"planes": rows, "added_points": int(len(Xa)), "seconds": round(time.perf_counter() - t0, 1)}
    return Xa, Na, Ca, report
