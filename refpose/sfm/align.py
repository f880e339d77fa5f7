"""Metric scale and gauge: a robust similarity transform onto known camera centres."""

from __future__ import annotations

import numpy as np
import pycolmap

from ..errors import InputError


def align_to_centres(rec, centres: dict, max_error: float = 0.5, source: str = "scale_reference.txt") -> dict:
    """Estimate tgt_from_src (LO-RANSAC Sim3) between the model's camera centres and ``centres``
    ({name: xyz}, metres), apply it to ``rec`` in place and return a report with residuals."""
    names = [n for n in centres if rec.find_image_with_name(n) is not None and rec.find_image_with_name(n).has_pose]
    if len(names) < 3:
        raise InputError(
            f"known camera centres: only {len(names)} of their {len(centres)} images are registered; at least 3 are needed to fix scale and gauge",
            source,
        )
    src = np.array([rec.find_image_with_name(n).projection_center() for n in names])
    tgt = np.array([np.asarray(centres[n], float) for n in names])
    opts = pycolmap.RANSACOptions()
    opts.max_error = max_error
    res = pycolmap.estimate_sim3d_robust(src, tgt, opts)
    if res is None or res["num_inliers"] < 3:
        raise InputError(
            f"known camera centres: no similarity transform fits 3 or more of {len(names)} camera centres within {max_error} m",
            source,
        )
    sim = res["tgt_from_src"]
    rec.transform(sim)
    aligned = np.array([rec.find_image_with_name(n).projection_center() for n in names])
    err = np.linalg.norm(aligned - tgt, axis=1)
    inl = np.asarray(res["inlier_mask"], bool)
    return {
        "images": len(names),
        "inliers": int(inl.sum()),
        "scale": float(sim.scale),
        "residual_median_m": float(np.median(err)),
        "residual_p90_m": float(np.percentile(err, 90)),
        "residual_max_m": float(err.max()),
        "outliers": sorted(n for n, ok in zip(names, inl) if not ok),
    }


def realign_to_base(rec, base, max_error: float = 0.5) -> dict:
    """Put ``rec`` (an extension of ``base`` whose base frames were adjusted with the new images) back into
    the base model's frame: the similarity transform that maps its base images' camera centres onto their
    centres in ``base`` (:func:`align_to_centres`; so the base model's scale and gauge, from
    scale_reference.txt where it was aligned), applied in place. Returns that report: its residuals are
    how far the base images' centres moved from their base positions."""
    centres = {im.name: im.projection_center() for im in base.images.values() if im.has_pose}
    return align_to_centres(rec, centres, max_error, source="the base model's camera centres")
