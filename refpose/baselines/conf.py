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
    # refpose.features.CONFS (d2net: with refine.d2net_weights); None: the refinement's refine.features, as
    # the paper matched D2-Net in both, so that the comparison isolates what the rendering adds
    learned_features: str | None = None
    triangulation_pairs: int = 5  # re-triangulation: each model image matched with this many covisible images
    max_epipolar_error_px: float = 4.0  # re-triangulation: matches farther from the known epipolar line are dropped
    sift_max_ratio: float = 0.8  # Lowe's ratio of the SIFT baseline's mutual matching (COLMAP's default)


# the refine settings a baseline registration uses: estimated and accepted exactly as a refined pose
ACCEPTANCE_KEYS = (
    "ransac_max_error_px",
    "cell_px",
    "min_effective_inliers",
    "min_matches",
    "refine_focal_length",
    "refine_extra_params",
)


# the keys each kind of job reads (a change of the others does not re-run it)
JOB_KEYS = {
    "sift": ("num_covisible", "sift_max_ratio"),
    "learned": ("num_covisible", "learned_features"),
    "learned_model": ("learned_features", "triangulation_pairs", "max_epipolar_error_px"),
}


def resolve(baselines: dict | None, refine: dict | None, job: str | None = None) -> dict:
    """The ``baselines`` section with ``learned_features`` resolved (None: the refinement's features),
    restricted to the keys that ``job`` (a key of JOB_KEYS; None: all) reads."""
    out = dict(baselines or {})
    # the validated config has every refine key; the library's default only for a partial section (no
    # import of the refine package, which needs pycolmap, while the workflow builds its DAG)
    if not out.get("learned_features"):
        if (refine or {}).get("features"):
            out["learned_features"] = refine["features"]
        else:
            from ..refine.conf import RefineConf

            out["learned_features"] = RefineConf.features
    return {k: v for k, v in out.items() if job is None or k in JOB_KEYS[job]}


def acceptance_settings(refine: dict | None) -> dict:
    """The keys of the ``refine`` section that the baseline registrations use (ACCEPTANCE_KEYS)."""
    return {k: v for k, v in (refine or {}).items() if k in ACCEPTANCE_KEYS}


def acceptance(refine: dict | None):
    """The refinement's settings (RefineConf) whose thresholds the baselines share: LO-RANSAC's
    ``ransac_max_error_px``, ``cell_px`` and ``min_effective_inliers``; intrinsics fixed as there."""
    from ..refine.conf import RefineConf

    return RefineConf.from_conf(refine)
