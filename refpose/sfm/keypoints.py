"""Keypoint adjustment: make the observations of each 3D point agree to a fraction of a pixel before the
final bundle adjustment, in the manner of Pixel-Perfect SfM (Lindenberger et al., ICCV 2021), with
image patches instead of CNN feature maps.

SIFT keypoints of one 3D point, detected independently in each image, scatter by a few tenths of a pixel
about the point's true projections (a DoG extremum moves with the viewpoint, the blur and the sampling).
That scatter, not the number of points, limits how well incremental SfM places the cameras (docs/sfm.md).
Here every track gets one reference observation (the one of median SIFT scale); each other observation is
moved to where its image best matches the reference's patch: Gauss-Newton on a 2D affine warp (the
observation's position and a 2×2 matrix, started from the two SIFT frames' similarity), on
mean- and contrast-normalised intensities, so that the track's observations all show the same surface
point. A move that ends with a poor match (ZNCC below ``min_zncc``), farther than ``max_move_px`` from
the SIFT position, on a flat reference patch or with samples outside the image is not made: that
observation keeps its SIFT position. Only the model's observations move; the database keeps SIFT's.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pycolmap
from scipy.ndimage import map_coordinates

from .. import io
from ..cameras import COLMAP_FROM_OPENCV
from ..errors import RefposeError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class KeypointConf:
    half: int = 7  # samples on each side of the keypoint: a (2 half + 1)² patch
    max_step_px: float = 3.0  # patch sample spacing in the reference image: SIFT scale / 2, within [1, this]
    iterations: int = 12  # Gauss-Newton iterations
    blur_sigma: float = 1.0  # Gaussian pre-blur (pixels) of the images the patches are sampled from
    min_zncc: float = 0.8  # a move is kept only if the warped patch matches the reference this well ...
    max_move_px: float = 2.0  # ... and ends this close to the SIFT position
    min_contrast: float = 0.01  # reference patches flatter than this (intensity std, 0..1) are not used


def _load(path: Path, sigma: float) -> np.ndarray:
    g = io.read_image(path, grayscale=True).astype(np.float32) / 255.0
    return cv2.GaussianBlur(g, (0, 0), sigma) if sigma > 0 else g


def _sample(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``img`` at COLMAP image coordinates (the top-left corner of the top-left pixel
    is (0, 0), so pixel (r, c) has its centre at (c + 0.5, r + 0.5))."""
    # scipy rather than cv2.remap (refpose.render.sample_points): remap interpolates in 1/32 px steps
    at = [y.ravel() - COLMAP_FROM_OPENCV, x.ravel() - COLMAP_FROM_OPENCV]
    return map_coordinates(img, at, order=1, mode="nearest").reshape(x.shape)


def _normalise(p: np.ndarray):
    mu = p.mean(1, keepdims=True)
    sd = p.std(1, keepdims=True) + 1e-6
    return (p - mu) / sd, sd


def _observations(rec):
    """(point3D id, image id, point2D index) of every observation of the model, as an (N, 3) array."""
    rows = [(pid, el.image_id, el.point2D_idx) for pid, pt in rec.points3D.items() for el in pt.track.elements]
    return np.array(rows, np.int64).reshape(-1, 3)


def _keypoint_frames(rec, database: Path) -> dict[int, np.ndarray]:
    """{model image id: the database's (K, 6) keypoints (x, y, a11, a12, a21, a22) of that image}, matched
    by image name; the model's point2D indices are indices into these."""
    frames = {}
    with pycolmap.Database.open(str(database)) as db:
        for iid, im in rec.images.items():
            if not im.has_pose:
                continue
            kp = np.asarray(db.read_keypoints(db.read_image_with_name(im.name).image_id), np.float64)
            if kp.shape[0] != im.num_points2D() or kp.shape[1] < 6:
                raise RefposeError(
                    f"{database}: image {im.name!r} has {kp.shape[0]} keypoints there but {im.num_points2D()} in the model"
                )
            frames[iid] = kp
    return frames


def adjust_keypoints(rec, database: Path, images: Path, conf: KeypointConf = KeypointConf(), threads: int = 1) -> dict:
    """Move the observations of ``rec`` (a pycolmap.Reconstruction, changed in place) onto their track's
    reference patch (module doc); ``database`` holds the SIFT keypoints the model was built from (their
    scale and orientation start each warp), ``images`` the image folder, ``threads`` the images worked on
    at once (the result does not depend on it). An observation whose move is not made keeps the position
    it has in ``rec``. Returns a report."""
    t0 = time.perf_counter()
    obs = _observations(rec)
    report = {"observations": int(len(obs)), "tracks": int(rec.num_points3D())}
    if not len(obs):
        return {**report, "adjusted": 0, "seconds": 0.0}
    kps = _keypoint_frames(rec, database)
    xy = np.array([kps[i][j, :2] for _, i, j in obs])
    frames = np.array([kps[i][j, 2:6] for _, i, j in obs]).reshape(-1, 2, 2)
    names = {int(iid): rec.images[int(iid)].name for iid in np.unique(obs[:, 1])}
    new_xy, status = adjust_observations(
        obs[:, 0], obs[:, 1], xy, frames, lambda iid: _load(images / names[iid], conf.blur_sigma), conf, threads
    )
    for k in np.flatnonzero(status == ADJUSTED):
        rec.images[int(obs[k, 1])].points2D[int(obs[k, 2])].xy = new_xy[k]
    moved = np.linalg.norm(new_xy - xy, axis=1)[status == ADJUSTED]
    report.update(
        {
            "adjusted": int((status == ADJUSTED).sum()),
            "references": int((status == REFERENCE).sum()),
            "kept_sift": {why: int((status == code).sum()) for code, why in KEPT.items()},
            "move_px_median": float(np.median(moved)) if len(moved) else 0.0,
            "move_px_p90": float(np.percentile(moved, 90)) if len(moved) else 0.0,
            "settings": dict(conf.__dict__),
            "seconds": round(time.perf_counter() - t0, 1),
        }
    )
    log.info(
        f"keypoint adjustment: {report['adjusted']} of {len(obs) - report['references']} observations moved "
        f"(median {report['move_px_median']:.2f} px) in {report['seconds']} s on {threads} thread(s)"
    )
    return report


REFERENCE, ADJUSTED, FLAT_REFERENCE, POOR_MATCH, MOVED_TOO_FAR, OUTSIDE_IMAGE = range(6)
# the statuses of observations not moved, and their names in the report: why they keep SIFT's position
KEPT = {
    FLAT_REFERENCE: "flat_reference",
    POOR_MATCH: "poor_match",
    MOVED_TOO_FAR: "moved_too_far",
    OUTSIDE_IMAGE: "outside_image",
}


def adjust_observations(track, image, xy, frames, load, conf: KeypointConf = KeypointConf(), threads: int = 1):
    """The array form of :func:`adjust_keypoints`. Observation k is of track ``track[k]`` in image
    ``image[k]`` at ``xy[k]`` (COLMAP pixel coordinates) with the SIFT frame ``frames[k]`` (2×2: the
    keypoint's scale and orientation, a unit patch offset -> pixels); ``load(image id)`` gives that
    image as float32 grey levels in [0, 1] (blurred as wanted). Returns (new xy, status): per
    observation REFERENCE (its track's reference, not moved), ADJUSTED, or a KEPT code (not moved).
    Each image is loaded twice at most, ``threads`` images at a time (threads, not processes: the
    sampling and the solves release the GIL); every image's rows are computed from that image and the
    reference patches alone, so the result is the same on any number of threads."""
    track, image = np.asarray(track), np.asarray(image)
    xy, frames = np.asarray(xy, np.float64), np.asarray(frames, np.float64)
    n = len(track)
    scale = np.sqrt(np.abs(np.linalg.det(frames)))
    # one reference per track: its observation of median SIFT scale
    order = np.lexsort((scale, track))
    _, start, count = np.unique(track[order], return_index=True, return_counts=True)
    ref = order[start + count // 2]
    ref_of = np.empty(n, np.int64)
    ref_of[order] = np.repeat(ref, count)
    u = np.arange(-conf.half, conf.half + 1, dtype=np.float64)
    U, V = (a.ravel() for a in np.meshgrid(u, u))
    step = np.clip(scale / 2.0, 1.0, conf.max_step_px)  # sample spacing, used at the reference rows

    # pass 1: the reference patches (normalised), image by image
    patch = np.zeros((n, len(U)), np.float32)  # filled at the reference rows only
    contrast = np.zeros(n)

    def reference_patches(iid):
        rows = ref[image[ref] == iid]
        g = load(int(iid))
        X = xy[rows, :1] + step[rows, None] * U
        Y = xy[rows, 1:] + step[rows, None] * V
        patch[rows], sd = _normalise(_sample(g, X, Y))  # rows of this image only
        contrast[rows] = sd[:, 0]

    # pass 2: each other observation's warp, image by image
    is_ref = np.zeros(n, bool)
    is_ref[ref] = True
    targets = np.flatnonzero(~is_ref)
    new_xy = xy.copy()
    status = np.full(n, REFERENCE, np.int8)

    def warp_image(iid):
        rows = targets[image[targets] == iid]
        rr = ref_of[rows]
        g = load(int(iid))
        M = frames[rows] @ np.linalg.inv(frames[rr])  # reference offsets -> this image's, from the SIFT frames
        t, zncc, inside = _align(
            g, xy[rows], M, patch[rr].astype(np.float64), step[rr, None] * U, step[rr, None] * V, conf.iterations
        )
        move = np.linalg.norm(t - xy[rows], axis=1)
        st = np.full(len(rows), ADJUSTED, np.int8)
        st[~inside] = OUTSIDE_IMAGE  # the later reasons take precedence
        st[~(move <= conf.max_move_px)] = MOVED_TOO_FAR
        st[~(zncc >= conf.min_zncc)] = POOR_MATCH
        st[contrast[rr] < conf.min_contrast] = FLAT_REFERENCE
        status[rows] = st  # rows of this image only
        new_xy[rows[st == ADJUSTED]] = t[st == ADJUSTED]

    with ThreadPoolExecutor(max(1, int(threads))) as pool:
        list(pool.map(reference_patches, np.unique(image[ref])))  # every reference patch before any warp
        for done, _ in enumerate(pool.map(warp_image, np.unique(image[targets])), 1):
            if done % 25 == 0:
                log.info(f"keypoint adjustment: {done} images done")
    return new_xy, status


def _align(g, t, M, Ir, du, dv, iterations: int):
    """Gauss-Newton on the affine warps x = t + M (du, dv) that make image ``g`` match the normalised
    reference patches ``Ir`` (one row per observation, sampled at offsets (du, dv) about the reference
    keypoint); intensities mean- and contrast-normalised. Returns (t, ZNCC at the end, whether every
    sample lies inside the image)."""
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    t, M = t.copy(), M.copy()

    def warp():
        return t[:, :1] + M[:, 0, :1] * du + M[:, 0, 1:] * dv, t[:, 1:] + M[:, 1, :1] * du + M[:, 1, 1:] * dv

    for _ in range(iterations):
        X, Y = warp()
        In, sd = _normalise(_sample(g, X, Y))
        Gx, Gy = _sample(gx, X, Y) / sd, _sample(gy, X, Y) / sd
        J = np.stack([Gx, Gy, Gx * du, Gx * dv, Gy * du, Gy * dv], -1)
        J -= J.mean(1, keepdims=True)  # the mean normalisation's derivative
        H = np.einsum("npi,npj->nij", J, J) + 1e-6 * np.eye(6)
        b = np.einsum("npi,np->ni", J, In - Ir)
        dp = -np.linalg.solve(H, b[..., None])[..., 0]
        t += dp[:, :2]
        M += dp[:, 2:].reshape(-1, 2, 2)
    X, Y = warp()
    In, _ = _normalise(_sample(g, X, Y))
    h, w = g.shape
    lo = COLMAP_FROM_OPENCV  # the first pixel's centre; the last one's is at w - lo, h - lo
    inside = (X.min(1) >= lo) & (Y.min(1) >= lo) & (X.max(1) <= w - lo) & (Y.max(1) <= h - lo)
    return t, (In * Ir).mean(1), inside


def final_adjustment(
    rec, database: Path, images: Path, conf, refine_intrinsics: bool, threads: int, constant_frames=(), keypoint_threads: int = 1
):
    """The mapper's model made more accurate (docs/sfm.md), in place: its keypoints adjusted
    (``conf.keypoint_adjustment``, on ``keypoint_threads``), then one global bundle adjustment with a
    Cauchy loss of ``conf.final_ba_cauchy_px`` (least squares at 0), run to convergence on ``threads``,
    the frames of ``constant_frames`` held. ``conf``: the ``sfm`` settings (refpose.sfm.conf.SfmConf).
    Returns the report, or None when neither is asked for."""
    if not conf.keypoint_adjustment and conf.final_ba_cauchy_px <= 0:
        return None
    out = {"keypoints": adjust_keypoints(rec, database, images, threads=keypoint_threads) if conf.keypoint_adjustment else None}
    out["bundle_adjustment"] = bundle_adjustment(rec, conf.final_ba_cauchy_px, refine_intrinsics, threads, constant_frames)
    return out


def bundle_adjustment(
    rec, cauchy_px: float, refine_intrinsics: bool, threads: int, constant_frames=(), max_iterations: int = 2000
) -> dict:
    """Global bundle adjustment of ``rec`` in place with a Cauchy loss of ``cauchy_px`` (an observation
    that misses by much more counts little: SIFT keypoints on depth edges and mismatches; 0: least
    squares), run to convergence: the weak, large-scale modes of a street-long model converge slowly (hundreds of
    iterations, where COLMAP's default of 100 stops short). Principal points stay fixed; focal length and
    distortion are refined only with ``refine_intrinsics``. The frames of ``constant_frames`` (frame ids)
    keep their poses and their images' cameras their intrinsics: an extended model's base frames."""
    t0 = time.perf_counter()
    o = pycolmap.BundleAdjustmentOptions()
    o.refine_focal_length = refine_intrinsics
    o.refine_extra_params = refine_intrinsics
    o.refine_principal_point = False
    o.print_summary = False
    if cauchy_px > 0:
        o.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
        o.ceres.loss_function_scale = float(cauchy_px)
    o.ceres.solver_options.max_num_iterations = int(max_iterations)
    o.ceres.solver_options.num_threads = int(threads)
    rec.update_point_3d_errors()
    before = float(rec.compute_mean_reprojection_error())
    if constant_frames:
        config = pycolmap.BundleAdjustmentConfig()
        for iid, im in rec.images.items():
            if im.has_pose:
                config.add_image(iid)
        held = set(constant_frames)
        for fid in held:
            config.set_constant_rig_from_world_pose(fid)
        for im in rec.images.values():
            if im.has_pose and im.frame_id in held:
                config.set_constant_cam_intrinsics(im.camera_id)
        pycolmap.create_default_bundle_adjuster(o, config, rec).solve()
    else:
        pycolmap.bundle_adjustment(rec, o)
    rec.update_point_3d_errors()
    out = {
        "loss": "cauchy" if cauchy_px > 0 else "squared",
        "cauchy_px": float(cauchy_px),
        "mean_reprojection_error_px_before": before,
        "mean_reprojection_error_px_after": float(rec.compute_mean_reprojection_error()),
        "seconds": round(time.perf_counter() - t0, 1),
    }
    log.info(
        f"final bundle adjustment ({out['loss']}, {cauchy_px} px): mean reprojection error "
        f"{before:.3f} -> {out['mean_reprojection_error_px_after']:.3f} px in {out['seconds']} s"
    )
    return out
