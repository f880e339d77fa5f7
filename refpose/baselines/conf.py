"""The ``baselines`` settings (the config section's keys and their defaults; tests/test_config.py checks
that the schema agrees). The registration thresholds are not repeated here: a baseline pose is estimated
and accepted exactly as a refined one, with the ``refine`` section's ``ransac_max_error_px``,
``cell_px`` and ``min_effective_inliers`` (:func:`acceptance`)."""

from __future__ import annotations

from dataclasses import dataclass

from ..config import Section

METHODS = ("sift", "learned")


@dataclass(frozen=True)
class BaselineConf(Section):
    num_covisible: int = 20  # the paper's: the day photo plus the 20 model images sharing most 3D points with it
    learned_features: str = "aliked+lightglue"  # refpose.features.CONFS (d2net: with refine.d2net_weights)
    triangulation_pairs: int = 5  # re-triangulation: each model image matched with this many covisible images
    max_epipolar_error_px: float = 4.0  # re-triangulation: matches farther from the known epipolar line are dropped
    sift_max_ratio: float = 0.8  # Lowe's ratio of the SIFT baseline's mutual matching (COLMAP's default)


def acceptance(refine: dict | None):
    """The refinement's settings (RefineConf) whose thresholds the baselines share: LO-RANSAC's
    ``ransac_max_error_px``, ``cell_px`` and ``min_effective_inliers``; intrinsics fixed as there."""
    from ..refine.conf import RefineConf

    return RefineConf.from_conf(refine)
