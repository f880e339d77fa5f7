"""Initial poses of the night queries (DESIGN.md, rules/initial.smk): a given pose from
``initial_poses.txt``, or the registered pose of the query's day photo from ``day_night_pairs.txt``
(taken beside it, so its camera stands where the night camera stood). Which wins when a query has both
is configurable; a query with neither is reported and skipped."""

from __future__ import annotations

from .dataset import Dataset
from .poses import Pose, image_pose

SOURCES = ("given", "day_photo")


def initial_poses(ds: Dataset, extended, prefer: str = "given") -> tuple[dict[str, Pose], dict]:
    """Return ({query: pose}, report). ``extended`` is the extended SfM model (pycolmap), in which the
    day photos are registered; ``prefer`` is the source used when a query has both."""
    if prefer not in SOURCES:
        raise ValueError(f"prefer must be one of {SOURCES}, not {prefer!r}")
    day_of: dict[str, list[str]] = {}
    for q, d in ds.pairs:
        day_of.setdefault(q, []).append(d)
    order = (prefer,) + tuple(s for s in SOURCES if s != prefer)
    poses, sources, skipped = {}, {}, {}
    for q in ds.queries:
        reasons = []
        for src in order:
            if src == "given":
                if q in ds.initial:
                    poses[q], sources[q] = ds.initial[q], "given"
                    break
            else:
                photos = day_of.get(q, [])
                reg = [d for d in photos if (im := extended.find_image_with_name(d)) is not None and im.has_pose]
                if reg:
                    poses[q], sources[q] = image_pose(extended.find_image_with_name(reg[0])), f"day_photo:{reg[0]}"
                    break
                if photos:
                    reasons.append(f"its day photo{'s' if len(photos) > 1 else ''} {', '.join(photos)} did not register in the extended model")
        else:
            skipped[q] = "; ".join(reasons) or "no initial pose in initial_poses.txt and no day photo in day_night_pairs.txt"
    report = {
        "queries": len(ds.queries),
        "with_initial_pose": len(poses),
        "prefer": prefer,
        "from_given": sum(s == "given" for s in sources.values()),
        "from_day_photo": sum(s.startswith("day_photo") for s in sources.values()),
        "source": sources,
        "skipped": skipped,
    }
    return poses, report
