"""Initial poses of the night queries (DESIGN.md, rules/initial.smk), one query at a time: a given pose
from ``initial_poses.txt``, or the pose of the query's day photo from ``day_night_pairs.txt`` (taken
beside it, so its camera stands where the night camera stood): registered in the extended model when the
photo is in ``extra_day_images.txt`` (or a database/sequence image), else localized on its own against
the fixed model (refpose.sfm.localize). Which wins when a query has both is configurable; a query with
neither is recorded as skipped, with the reason."""

from __future__ import annotations

from dataclasses import dataclass

from .config import Section
from .poses import Pose, image_pose

SOURCES = ("given", "day_photo")


@dataclass(frozen=True)
class InitialConf(Section):
    """The ``initial`` config section."""

    prefer: str = "given"  # the source used when a query has both a given pose and a day photo


def query_spec(name: str, cameras: dict, pairs, given: dict) -> dict:
    """One query's spec (what :func:`initial_pose` takes) from the dataset's lists: its camera record
    (io.read_camera_records), its given pose (Pose) and its day photo. refpose.plan makes it while the
    workflow builds its DAG; a synthetic dataset's job makes it from the lists it declares."""
    day = dict(pairs).get(name)
    cam = {k: v for k, v in cameras[name].items() if k != "line"}
    return {"name": name, "camera": cam, "given": given[name].to_record(center=False) if name in given else None, "day": day}


def initial_pose(spec: dict, extended=None, localized: dict | None = None, prefer: str = InitialConf.prefer) -> dict:
    """The initial-pose record of one query: ``spec`` from :func:`query_spec` (or refpose.plan), the
    extended model (pycolmap, where its day photo may be registered) and/or the day photo's localization
    record. Returns {query, camera, day (its day photo or None, whatever the source: the registration
    baselines match the query against it), status ('ok' | 'skipped'), source, pose (record or None),
    reason, localized (the pose is a localized day photo's)}."""
    if prefer not in SOURCES:
        raise ValueError(f"prefer must be one of {SOURCES}, not {prefer!r}")
    name, day = spec["name"], spec.get("day")
    order = (prefer,) + tuple(s for s in SOURCES if s != prefer)
    reasons = []
    for src in order:
        if src == "given":
            if spec.get("given"):
                return _record(spec, "given", Pose.from_record(spec["given"]), "given in initial_poses.txt")
        elif day:
            im = extended.find_image_with_name(day) if extended is not None else None
            if im is not None and im.has_pose:
                return _record(spec, f"day_photo:{day}", image_pose(im), f"day photo {day} registered in the extended model")
            if localized is not None and localized.get("status") == "localized":
                return _record(
                    spec,
                    f"day_photo:{day}",
                    Pose.from_record(localized["pose"]),
                    f"day photo {day} localized against the extended model ({localized.get('reason', '')})",
                    localized=True,
                )
            why = localized.get("reason") if localized else "not registered in the extended model"
            reasons.append(f"its day photo {day}: {why}")
    reason = "; ".join(reasons) or "no initial pose in initial_poses.txt and no day photo in day_night_pairs.txt"
    return {
        "query": name,
        "camera": spec.get("camera"),
        "day": day,
        "status": "skipped",
        "source": None,
        "pose": None,
        "reason": reason,
        "localized": False,
    }


def _record(spec, source, pose: Pose, reason, localized: bool = False) -> dict:
    """An 'ok' record; ``localized``: the pose is that of a day photo localized on its own."""
    return {
        "query": spec["name"],
        "camera": spec.get("camera"),
        "day": spec.get("day"),
        "status": "ok",
        "source": source,
        "pose": pose.to_record(center=False),
        "reason": reason,
        "localized": localized,
    }


def collect(records: list[dict], prefer: str) -> tuple[dict[str, Pose], dict]:
    """({query: pose}, report) of the per-query records, in their order."""
    poses = {r["query"]: Pose.from_record(r["pose"]) for r in records if r["status"] == "ok"}
    sources = {r["query"]: r["source"] for r in records if r["status"] == "ok"}
    report = {
        "queries": len(records),
        "with_initial_pose": len(poses),
        "prefer": prefer,
        "from_given": sum(s == "given" for s in sources.values()),
        "from_day_photo": sum(s.startswith("day_photo") for s in sources.values()),
        "from_localized_day_photo": sum(r["status"] == "ok" and r["localized"] for r in records),
        "source": sources,
        "skipped": {r["query"]: r["reason"] for r in records if r["status"] != "ok"},
    }
    return poses, report
