"""The packaged dataset's tables and its public / withheld release, from the workflow's per-query records
(refine/, initial/, baselines/<method>/ JSON; refine/<query>_inliers.parquet; uncertainty.parquet and
uncertainty_summary.json; sfm/reference). Rows follow the records' order (the dataset's query list), so
two runs on the same records write identical files."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from .. import io
from ..baselines.conf import METHODS
from ..errors import InputError
from ..evaluate import metrics as M
from ..poses import Pose, pose_difference
from . import schema
from .review import Decision, decide

# Published with the release (public/thresholds.json): the evaluation's own (refpose.evaluate.metrics,
# their one home), so that a benchmark's users know what they are scored with.
THRESHOLDS = {
    "position_rotation": [list(t) for t in M.FIXED_THRESHOLDS["pose"]],  # metres, degrees
    "position_rotation_original": [list(t) for t in M.FIXED_THRESHOLDS["pose_original"]],
    "max_reprojection_px": list(M.REPROJECTION_PX),
    "dcre_diagonal": list(M.DCRE_DIAGONAL),
    "per_image": {"estimates": [name for name, _, _ in M.PER_IMAGE], "statistic": M.STATISTIC},
    "comparison": "strict: an error counts within a threshold when it is below it (<)",
}


def finest_threshold(thresholds: dict) -> tuple[float, float]:
    """The finest (position m, rotation deg) threshold of a thresholds.json record."""
    pos, rot = min(thresholds["position_rotation"])
    return float(pos), float(rot)


def _by_query(paths, what: str) -> dict[str, dict]:
    out = {}
    for p in paths:
        r = io.read_json(p)
        if "query" not in r:
            raise InputError(f"{what} record without a 'query' key", p)
        out[r["query"]] = r
    return out


def load_records(refine, initial, baselines: dict[str, list]) -> dict[str, dict]:
    """{query: {"refine", "initial", "baselines": {method: record}}} in the refine records' order; every
    query must have an initial record (InputError naming the one that has none)."""
    ref, ini = _by_query(refine, "refine"), _by_query(initial, "initial")
    base = {m: _by_query(paths, f"{m} baseline") for m, paths in baselines.items()}
    out = {}
    for q, r in ref.items():
        if q not in ini:
            raise InputError(f"query {q!r} has a refine record but no initial record among the inputs")
        out[q] = {"refine": r, "initial": ini[q], "baselines": {m: b[q] for m, b in base.items() if q in b}}
    return out


def decisions(recs: dict[str, dict], review: dict, review_path=None) -> dict[str, Decision]:
    return {q: decide(r["refine"], r["initial"], r["baselines"], review.get(q), review_path) for q, r in recs.items()}


def released_pose(rec: dict, d: Decision) -> Pose | None:
    if d.pose_source is None:
        return None
    if d.pose_source == "refined":
        return Pose.from_record(rec["refine"]["pose"])
    if d.pose_source == "initial":
        return Pose.from_record(rec["initial"]["pose"])
    return Pose.from_record(rec["baselines"][d.pose_source.split(":", 1)[1]]["pose"])


def _selected_effective(r: dict):
    its, sel = r.get("iterations") or [], r.get("selected_iteration")
    return its[sel - 1].get("effective_inliers") if its and sel else None


def queries_table(recs, dec):
    rows = []
    for q, rec in recs.items():
        r, i, d = rec["refine"], rec["initial"], dec[q]
        cam = i["camera"]
        rows.append(
            {
                "name": q,
                "camera_model": cam["model"],
                "width": int(cam["width"]),
                "height": int(cam["height"]),
                "params": [float(v) for v in cam["params"]],
                "day_photo": i.get("day"),
                "initial_source": i.get("source"),
                "status": r["status"],
                "reason": r["reason"],
                "effective_inliers": _selected_effective(r),
                "accepted": r["status"] == "accepted",
                "pose_source": d.pose_source,
                "split": "released" if d.released else "excluded",
                "decision": d.decision,
                "decision_reason": d.reason,
                "review_action": d.review_action,
            }
        )
    return schema.to_table("queries", rows)


def _pose_columns(p: Pose | None) -> dict:
    keys = ("qw", "qx", "qy", "qz", "tx", "ty", "tz")
    return dict(zip(keys, [*map(float, p.q), *map(float, p.t)])) if p is not None else dict.fromkeys(keys)


def released(recs, dec):
    """(query, its records, its decision, its released pose) of every query that releases a pose."""
    for q, rec in recs.items():
        pose = released_pose(rec, dec[q])
        if pose is not None:
            yield q, rec, dec[q], pose


def reference_poses_table(recs, dec, reported: dict):
    rows = []
    for q, rec, d, pose in released(recs, dec):
        r = rec["refine"]
        refined = d.pose_source == "refined"
        u = reported.get(q) if refined else None  # the uncertainty is the refined pose's
        c = pose.center
        rows.append(
            {
                "name": q,
                **_pose_columns(pose),
                "cx": float(c[0]),
                "cy": float(c[1]),
                "cz": float(c[2]),
                "status": r["status"],
                "pose_source": d.pose_source,
                "selected_iteration": r.get("selected_iteration") if refined else None,
                "features": r.get("features") if refined else None,
                "renderer": r.get("renderer") if refined else None,
                "uncertainty_position_m": u["position_m"] if u else None,
                "uncertainty_rotation_deg": u["rotation_deg"] if u else None,
            }
        )
    return schema.to_table("reference_poses", rows)


def _iteration_rows(q, attempt, features, final, its, selected):
    for it in its:
        yield {
            "query": q,
            "attempt": attempt,
            "features": features,
            "final": final,
            "iteration": it["iteration"],
            "matches": it.get("matches"),
            "inliers": it.get("inliers"),
            "effective_inliers": it.get("effective_inliers"),
            "mean_reprojection_error_px": it.get("mean_reprojection_error_px"),
            "change_position_m": it.get("change_position_m"),
            "change_rotation_deg": it.get("change_rotation_deg"),
            "seconds": (it.get("seconds") or {}).get("total"),
            "selected": final and it["iteration"] == selected,
        }


def iterations_table(recs):
    rows = []
    for q, rec in recs.items():
        r = rec["refine"]
        attempts = r.get("attempts") or []
        for k, a in enumerate(attempts):
            rows += _iteration_rows(q, k, a["features"], False, a.get("iterations") or [], None)
        rows += _iteration_rows(q, len(attempts), r.get("features"), True, r.get("iterations") or [], r.get("selected_iteration"))
    return schema.to_table("iterations", rows)


def _read_points(path, q):
    import pyarrow.parquet as pq

    t = pq.read_table(path)
    missing = [c for c in ("u", "v", "X", "Y", "Z") if c not in t.column_names]
    if missing:
        raise InputError(f"no column(s) {missing} (expected u v X Y Z)", path)
    return {"query": [q] * t.num_rows, **{c: t.column(c).to_numpy().astype(np.float64) for c in ("u", "v", "X", "Y", "Z")}}


def points_table(name: str, paths: dict[str, str], queries):
    """Table ``name`` (inliers, dcre_points) of the per-query u v X Y Z files of ``queries``."""
    import pyarrow as pa

    parts = [_read_points(paths[q], q) for q in queries if q in paths]
    sch = schema.TABLES[name][1]
    if not parts:
        return sch.empty_table()
    cols = {c: np.concatenate([p[c] for p in parts]) if c != "query" else sum((p[c] for p in parts), []) for c in sch.names}
    return pa.Table.from_pydict(cols, schema=sch)


def uncertainties_table(uncertainty, queries):
    """The rows of uncertainty.parquet (a DataFrame) of ``queries``, with the table's schema."""
    keep = uncertainty[uncertainty["query"].isin(list(queries))]
    return schema.to_table("uncertainties", keep)


def baselines_table(recs):
    rows = []
    for q, rec in recs.items():
        for m in METHODS:
            b = rec["baselines"].get(m)
            if b is None:
                continue
            pose = Pose.from_record(b["pose"]) if b.get("pose") else None
            rows.append(
                {
                    "query": q,
                    "method": m,
                    **_pose_columns(pose),
                    "status": b["status"],
                    "reason": b.get("reason"),
                    "inliers": b.get("num_inliers"),
                    "effective_inliers": b.get("num_effective_inliers"),
                }
            )
    return schema.to_table("baselines", rows)


def previous_release(folder) -> dict | None:
    """{"version", "poses": {name: Pose}, "excluded": set} of a previous release's packaged folder."""
    if folder is None:
        return None
    manifest = io.read_json(Path(folder) / schema.MANIFEST)
    ref = schema.read_table(folder, "reference_poses").to_pylist()
    qs = schema.read_table(folder, "queries").to_pylist()
    poses = {r["name"]: Pose([r["qw"], r["qx"], r["qy"], r["qz"]], [r["tx"], r["ty"], r["tz"]]) for r in ref}
    return {"version": manifest.get("version"), "poses": poses, "excluded": {r["name"] for r in qs if r["split"] == "excluded"}}


def pose_differences_table(recs, dec, previous: dict | None):
    """Each released pose against the baselines, the initial pose and (with ``previous``) the previous
    release: refpose.poses.pose_difference, null where the other has no pose."""
    rows = []
    for q, rec, d, pose in released(recs, dec):
        others = []
        for m in METHODS:
            b = rec["baselines"].get(m)
            others.append((m, b["status"] if b else "missing", Pose.from_record(b["pose"]) if b and b.get("pose") else None))
        ip = rec["initial"].get("pose")
        others.append(("initial", "ok" if ip else "none", Pose.from_record(ip) if ip else None))
        if previous is not None:
            p = previous["poses"].get(q)
            st = "released" if p is not None else "excluded" if q in previous["excluded"] else "missing"
            others.append(("previous", st, p))
        for against, status, other in others:
            dpos, drot = pose_difference(pose, other) if other is not None else (None, None)
            rows.append(
                {
                    "query": q,
                    "pose_source": d.pose_source,
                    "against": against,
                    "against_status": status,
                    "position_m": dpos,
                    "rotation_deg": drot,
                }
            )
    return schema.to_table("pose_differences", rows)


# --- the public release ------------------------------------------------------------------------


def write_public(out: Path, reference_model, recs, dec, text_model: bool) -> None:
    """public/: the reference model (COLMAP binary, copied file for file; COLMAP text too with
    ``text_model``), its database images, the released queries with intrinsics, the thresholds."""
    import pycolmap

    model_out = out / schema.PUBLIC_MODEL
    with io.atomic_dir(model_out) as tmp:
        for f in sorted(Path(reference_model).iterdir()):
            if f.is_file() and not f.name.startswith("."):  # not Snakemake's .snakemake_timestamp
                shutil.copy2(f, tmp / f.name)
    rec = pycolmap.Reconstruction(str(model_out))
    if text_model:
        t = out / schema.PUBLIC_MODEL_TEXT
        t.mkdir(parents=True, exist_ok=True)
        rec.write_text(str(t))
    names = sorted(im.name for im in rec.images.values())
    io.write_image_list(out / schema.PUBLIC_DB_IMAGES, names, header="database images of the reference model (public/model)")
    cams = {q: recs[q]["initial"]["camera"] for q in recs if dec[q].released}
    io.write_cameras(
        out / schema.PUBLIC_QUERIES,
        io.cameras_from_records(cams),
        header="night queries of the benchmark: name MODEL width height params (COLMAP camera models)",
    )
    io.write_json(out / schema.PUBLIC_THRESHOLDS, THRESHOLDS)


def write_tables(out: Path, tables: dict) -> None:
    for name, t in tables.items():
        schema.write_table(schema.table_path(out, name), t)


def build(recs, dec, inliers: dict, uncertainty, reported: dict, previous=None, dcre: dict | None = None) -> dict:
    """Every table but provenance: {name: pyarrow.Table}."""
    released = [q for q in recs if dec[q].released]
    refined = [q for q in released if dec[q].pose_source == "refined"]  # the inliers are the refined pose's
    return {
        "queries": queries_table(recs, dec),
        "iterations": iterations_table(recs),
        "pose_differences": pose_differences_table(recs, dec, previous),
        "reference_poses": reference_poses_table(recs, dec, reported),
        "uncertainties": uncertainties_table(uncertainty, refined),
        "inliers": points_table("inliers", inliers, refined),
        "dcre_points": points_table("dcre_points", dcre or {}, released),
        "baselines": baselines_table(recs),
    }


# --- the manifest ------------------------------------------------------------------------------


def manifest(dataset: str | Path, name: str, version: str, previous_version: str | None) -> dict:
    """manifest.json's content: the version and the one it diffs against; every table's rows and sha256;
    the public files (reference model included) and exports with their sha256; the excluded queries."""
    dataset = Path(dataset)
    tables = {}
    for t, (rel, _) in schema.TABLES.items():
        p = dataset / rel
        tables[t] = {"path": rel, "rows": schema.read_table(dataset, t).num_rows, "sha256": schema.sha256_file(p)}
    files = lambda sub: {  # noqa: E731
        p.relative_to(dataset).as_posix(): schema.sha256_file(p)
        for p in sorted((dataset / sub).rglob("*"))
        if p.is_file() and p.name != schema.SNAKEMAKE_TIMESTAMP
    }
    skip = (schema.PUBLIC_MODEL + "/", "public/exports/")
    qs = schema.read_table(dataset, "queries").to_pylist()
    return {
        "dataset": name,
        "version": version,
        "diffs_against": previous_version,
        "schema_version": schema.SCHEMA_VERSION,
        "queries": {"total": len(qs), "released": sum(r["split"] == "released" for r in qs)},
        "excluded": [{"name": r["name"], "reason": r["decision_reason"]} for r in qs if r["split"] == "excluded"],
        "tables": tables,
        "reference_model": files(schema.PUBLIC_MODEL),
        "public": {k: v for k, v in files("public").items() if not k.startswith(skip)},
        "exports": {**files("public/exports"), **files("withheld/exports")},
    }


# --- the whole step ----------------------------------------------------------------------------


def query_of(path: str | Path, suffix: str) -> str:
    """The query name of a per-query file ``<wildcard><suffix>`` (refpose.names)."""
    from ..names import from_wildcard

    n = Path(path).name
    if not n.endswith(suffix):
        raise InputError(f"not a per-query file ending in {suffix!r}", path)
    return from_wildcard(n[: -len(suffix)])


def package_dataset(
    out,
    refine,
    initial,
    baselines: dict,
    inliers,
    uncertainty,
    uncertainty_summary,
    reference,
    review=None,
    previous=None,
    dcre=(),
    text_model: bool = False,
) -> dict:
    """Write every table but provenance, and public/, into ``out`` (results/<ds>/dataset); return the
    decisions' counts (and the excluded queries) for the log."""
    import pandas as pd

    from .review import read_review

    out = Path(out)
    recs = load_records(refine, initial, baselines)
    rev = read_review(review, recs) if review else {}
    dec = decisions(recs, rev, review)
    reported = io.read_json(uncertainty_summary).get("reported_uncertainty") or {}
    tables = build(
        recs,
        dec,
        {query_of(p, "_inliers.parquet"): p for p in inliers},
        pd.read_parquet(uncertainty),
        reported,
        previous_release(previous),
        {query_of(p, ".parquet"): p for p in dcre},
    )
    write_tables(out, tables)
    write_public(out, reference, recs, dec, text_model)
    sources = {}
    for d in dec.values():
        sources[d.pose_source or "excluded"] = sources.get(d.pose_source or "excluded", 0) + 1
    return {"queries": len(recs), "pose_sources": sources, "excluded": {q: d.reason for q, d in dec.items() if not d.released}}
