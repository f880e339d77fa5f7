"""How hard day/night pairs are for classical features: OpenCV SIFT with Lowe's ratio test and the
inliers of a MAGSAC fundamental matrix, the measure DESIGN.md uses to tune the synthetic night."""

from __future__ import annotations

import logging
import time

import cv2
import numpy as np

from .errors import InputError
from .io import read_image

log = logging.getLogger(__name__)


def sift_inliers(
    img_a: np.ndarray, img_b: np.ndarray, ratio: float = 0.8, n_features: int = 8000, threshold_px: float = 1.5
) -> dict:
    """SIFT matches and F-matrix inliers between two grey images."""
    sift = cv2.SIFT_create(nfeatures=n_features)
    ka, da = sift.detectAndCompute(img_a, None)
    kb, db = sift.detectAndCompute(img_b, None)
    out = {"keypoints_a": len(ka), "keypoints_b": len(kb), "matches": 0, "inliers": 0}
    if da is None or db is None or len(ka) < 8 or len(kb) < 8:
        return out
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    out["matches"] = len(good)
    if len(good) >= 8:
        pa = np.float32([ka[m.queryIdx].pt for m in good])
        pb = np.float32([kb[m.trainIdx].pt for m in good])
        F, mask = cv2.findFundamentalMat(pa, pb, cv2.USAC_MAGSAC, threshold_px, 0.999, 10000)
        out["inliers"] = int(mask.sum()) if mask is not None else 0
    return out


def pair_difficulty(images_dir, pairs, threads: int = 1) -> dict:
    cv2.setNumThreads(max(1, int(threads)))
    per_pair = []
    t0 = time.perf_counter()
    skipped = {}
    for i, (night, day) in enumerate(pairs, start=1):
        try:  # a missing, empty or broken image skips its pair only: this is a diagnostic
            a = read_image(images_dir / night, grayscale=True)
            b = read_image(images_dir / day, grayscale=True)
        except InputError as e:
            skipped[night] = str(e)
            log.warning(f"{i}/{len(pairs)} {night} <-> {day}: skipped: {e}")
            continue
        r = sift_inliers(a, b)
        r.update(night=night, day=day)
        per_pair.append(r)
        log.info(f"{i}/{len(pairs)} {night} <-> {day}: {r['matches']} matches, {r['inliers']} inliers")
    inl = np.array([p["inliers"] for p in per_pair]) if per_pair else np.zeros(0)
    return {
        "measure": "OpenCV SIFT (8000 features, ratio 0.8) + MAGSAC fundamental matrix (1.5 px), night query vs its day photo",
        "n_pairs": len(per_pair),
        "inliers_median": float(np.median(inl)) if len(inl) else None,
        "inliers_min": int(inl.min()) if len(inl) else None,
        "inliers_max": int(inl.max()) if len(inl) else None,
        "fraction_below_50_inliers": float(np.mean(inl < 50)) if len(inl) else None,
        "seconds": round(time.perf_counter() - t0, 2),
        "pairs": per_pair,
        "skipped": skipped,
    }
