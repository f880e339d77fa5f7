"""Accuracy of the SfM stage and of the initial poses against ground truth (``results/<ds>/gt/sfm.json``)."""

from __future__ import annotations

from ..poses import Pose, reconstruction_poses
from .common import errors, fraction, median, p90, within


def evaluate(
    truth: dict[str, Pose],
    extended,
    initial: dict[str, Pose],
    db,
    extra,
    sequences,
    queries,
    info: dict | None = None,
    outlier_m: float = 1.0,
) -> dict:
    """Errors of the registered database, extra and sequence images (names) of the extended model (in
    its metric frame, no re-alignment: this is the absolute accuracy a benchmark would publish) and of
    the night queries' initial poses. ``info``: ground_truth/images.json (regions), where present."""
    est = reconstruction_poses(extended)
    info = info or {}
    out: dict = {}
    for key, names in (("db", db), ("extra", extra), ("sequence", sequences)):
        e = errors(est, truth, names)
        out[f"{key}_images"] = len(names)
        out[f"{key}_registered_fraction"] = fraction(len(e), len(names))
        out[f"{key}_position_error_median_m"] = median(v[0] for v in e.values())
        out[f"{key}_position_error_p90_m"] = p90(v[0] for v in e.values())
        out[f"{key}_rotation_error_median_deg"] = median(v[1] for v in e.values())
        out[f"{key}_outliers"] = sorted(n for n, v in e.items() if v[0] > outlier_m)
    q = list(queries)
    e = errors(initial, truth, q)
    out["initial_queries"] = len(q)
    out["initial_with_pose"] = len(e)
    out["initial_position_error_median_m"] = median(v[0] for v in e.values())
    out["initial_position_error_p90_m"] = p90(v[0] for v in e.values())
    out["initial_rotation_error_median_deg"] = median(v[1] for v in e.values())
    out["initial_within_0.5m_5deg"] = within(e, q, 0.5, 5.0)
    out["initial_within_5m_10deg"] = within(e, q, 5.0, 10.0)
    regions = sorted({info.get(n, {}).get("region", "unknown") for n in q})
    if len(regions) > 1:
        out["initial_position_error_median_m_by_region"] = {
            r: median(v[0] for n, v in e.items() if info.get(n, {}).get("region", "unknown") == r) for r in regions
        }
    out["outlier_threshold_m"] = outlier_m
    as_dict = lambda errs: {n: {"position_error_m": v[0], "rotation_error_deg": v[1]} for n, v in sorted(errs.items())}  # noqa: E731
    out["per_image"] = as_dict(errors(est, truth, list(db) + list(extra) + list(sequences)))
    out["per_query_initial"] = as_dict(e)
    return out
