"""The packaged dataset's tables: their explicit pyarrow schemas, file names and column descriptions (the
one home of all three; README.md's "The packaged dataset" documents the same columns, and
tests/test_package.py checks that it names every one). Every table is written with its schema and checked
against it when read: a missing or extra column, or a column of another type, is an InputError naming
the file.

Layout of ``results/<ds>/dataset/`` (``TABLES`` gives each table's path in it)::

    manifest.json                 version, the version diffed against, each table's rows and sha256, ...
    queries.parquet               one row per night query: camera, status, decision, release split
    iterations.parquet            one row per refinement iteration (every attempt) of every query
    pose_differences.parquet      the released poses against the baselines, the initial and the previous release
    provenance.parquet            one row per output file of the run (Snakemake's records)
    public/                       what a benchmark publishes (model, database list, queries, thresholds)
    withheld/                     what the evaluation server keeps (reference poses, uncertainties, inliers, ...)
    exports/                      visuallocalization.net, kapture 1.1, COLMAP
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import InputError
from ..io import atomic_path

SCHEMA_VERSION = 1


def _f(name: str, type_, description: str, nullable: bool = True) -> pa.Field:
    return pa.field(name, type_, nullable=nullable, metadata={"description": description})


_POSE = [
    _f("qw", pa.float64(), "rotation quaternion w of cam_from_world (COLMAP, x_cam = R x_world + t)"),
    _f("qx", pa.float64(), "quaternion x"),
    _f("qy", pa.float64(), "quaternion y"),
    _f("qz", pa.float64(), "quaternion z"),
    _f("tx", pa.float64(), "translation x of cam_from_world (metres)"),
    _f("ty", pa.float64(), "translation y"),
    _f("tz", pa.float64(), "translation z"),
]
_POINTS = [
    _f("query", pa.string(), "query name (path under images/)", False),
    _f("u", pa.float64(), "x pixel coordinate in the query image (COLMAP convention: 0.5 is the first pixel's centre)", False),
    _f("v", pa.float64(), "y pixel coordinate", False),
    _f("X", pa.float64(), "world X of the 3D point (metres)", False),
    _f("Y", pa.float64(), "world Y", False),
    _f("Z", pa.float64(), "world Z", False),
]

QUERIES = pa.schema(
    [
        _f("name", pa.string(), "query name (path under images/)", False),
        _f("camera_model", pa.string(), "COLMAP camera model (queries_with_intrinsics.txt)", False),
        _f("width", pa.int64(), "image width (pixels)", False),
        _f("height", pa.int64(), "image height (pixels)", False),
        _f("params", pa.list_(pa.float64()), "camera parameters in COLMAP's order for the model", False),
        _f("day_photo", pa.string(), "the day photo taken beside the query (day_night_pairs.txt); null: none"),
        _f("initial_source", pa.string(), "where the initial pose came from: given | day_photo:<image>; null: none"),
        _f("status", pa.string(), "the refinement's status: accepted | failed | skipped", False),
        _f("reason", pa.string(), "the refinement's reason for its status", False),
        _f("effective_inliers", pa.int64(), "effective inliers of the selected iteration (one per cell); null: none"),
        _f("accepted", pa.bool_(), "the refined pose was accepted (more than refine.min_effective_inliers)", False),
        _f("pose_source", pa.string(), "the released pose: refined | initial | baseline:sift | baseline:learned; null: excluded"),
        _f("split", pa.string(), "release split: released (in the benchmark) | excluded", False),
        _f("decision", pa.string(), "how the released pose (or the exclusion) was decided: default | review", False),
        _f("decision_reason", pa.string(), "why: the paper's rule that applied, or review.txt's reason", False),
        _f("review_action", pa.string(), "the action of review.txt for this query (its line); null: none"),
    ]
)

REFERENCE_POSES = pa.schema(
    [
        _f("name", pa.string(), "query name", False),
        *_POSE,
        _f("cx", pa.float64(), "camera centre x in the world (metres): -R^T t"),
        _f("cy", pa.float64(), "camera centre y"),
        _f("cz", pa.float64(), "camera centre z"),
        _f("status", pa.string(), "the refinement's status: accepted | failed | skipped", False),
        _f("pose_source", pa.string(), "refined | initial | baseline:sift | baseline:learned", False),
        _f("selected_iteration", pa.int64(), "the refinement iteration whose pose is released (pose_source refined); else null"),
        _f("features", pa.string(), "the feature configuration that produced the refined pose (refpose.features.CONFS)"),
        _f("renderer", pa.string(), "the renderer of the refinement: pyrender | raycast"),
        _f(
            "uncertainty_position_m",
            pa.float64(),
            "the reported position uncertainty (uncertainty.reported x reported_multiple); null: none",
        ),
        _f("uncertainty_rotation_deg", pa.float64(), "the reported rotation uncertainty (degrees); null: none"),
    ]
)

ITERATIONS = pa.schema(
    [
        _f("query", pa.string(), "query name", False),
        _f("attempt", pa.int64(), "0, 1, ...: the feature configurations tried in turn (refine.fallback_features)", False),
        _f("features", pa.string(), "the attempt's feature configuration", False),
        _f("final", pa.bool_(), "this attempt's result is the refinement's result", False),
        _f("iteration", pa.int64(), "1, 2, ... within the attempt", False),
        _f("matches", pa.int64(), "matches between the real image and the rendering"),
        _f("inliers", pa.int64(), "LO-RANSAC inliers"),
        _f("effective_inliers", pa.int64(), "inliers, at most one per cell of refine.cell_px"),
        _f("mean_reprojection_error_px", pa.float64(), "mean reprojection error of the inliers (pixels)"),
        _f("change_position_m", pa.float64(), "how far the camera centre moved in this iteration (metres)"),
        _f("change_rotation_deg", pa.float64(), "how far the camera turned in this iteration (degrees)"),
        _f("seconds", pa.float64(), "the iteration's time: render, extract, match, solve"),
        _f("selected", pa.bool_(), "the final attempt's selected iteration (its pose is the refined pose)", False),
    ]
)

INLIERS = pa.schema(_POINTS)
DCRE_POINTS = pa.schema(_POINTS)

UNCERTAINTIES = pa.schema(
    [
        _f("query", pa.string(), "query name", False),
        _f("estimator", pa.string(), "sampling | first_order | monte_carlo | prev_iter; null: the query has no estimate"),
        _f("fraction", pa.float64(), "sampling: the fraction of the inliers in each subset; else null"),
        _f("status", pa.string(), "ok, or why the estimate is missing"),
        _f("n", pa.float64(), "poses behind the estimate (draws, samples, runs)"),
        _f("position_median_m", pa.float64(), "median position difference to the reference pose (metres)"),
        _f("position_p90_m", pa.float64(), "90th percentile of the position differences"),
        _f("rotation_median_deg", pa.float64(), "median rotation difference (degrees)"),
        _f("rotation_p90_deg", pa.float64(), "90th percentile of the rotation differences"),
    ]
)

BASELINES = pa.schema(
    [
        _f("query", pa.string(), "query name", False),
        _f("method", pa.string(), "sift | learned", False),
        *_POSE,
        _f("status", pa.string(), "registered | failed", False),
        _f("reason", pa.string(), "why"),
        _f("inliers", pa.int64(), "LO-RANSAC inliers; null: no registration"),
        _f("effective_inliers", pa.int64(), "effective inliers; null: none"),
    ]
)

POSE_DIFFERENCES = pa.schema(
    [
        _f("query", pa.string(), "query name (released queries)", False),
        _f("pose_source", pa.string(), "the released pose's source (queries.pose_source)", False),
        _f("against", pa.string(), "the other pose: sift | learned | initial | previous (the previous release)", False),
        _f(
            "against_status",
            pa.string(),
            "its status: registered | failed | missing (baselines); ok | none (initial); released | excluded | missing (previous)",
            False,
        ),
        _f("position_m", pa.float64(), "distance between the camera centres (metres); null: the other has no pose"),
        _f("rotation_deg", pa.float64(), "rotation between the two (degrees); null: the other has no pose"),
    ]
)

_FILE = pa.struct([pa.field("path", pa.string()), pa.field("sha256", pa.string())])
PROVENANCE = pa.schema(
    [
        _f("output", pa.string(), "the output file (or folder), relative to the working directory", False),
        _f("rule", pa.string(), "the rule that made it", False),
        _f("sha256", pa.string(), "the output's sha256 now (a folder: of its files' relative paths and hashes)"),
        _f("inputs", pa.list_(_FILE), "its job's input files with their sha256 (Snakemake's where it recorded one)", False),
        _f("params", pa.list_(pa.string()), "its job's params as Snakemake recorded them", False),
        _f("code", pa.string(), "the rule's code as Snakemake recorded it (its script line)"),
        _f(
            "code_version",
            pa.string(),
            "refpose's version when packaged: git describe [--dirty], or the installed version",
            False,
        ),
        _f(
            "software",
            pa.map_(pa.string(), pa.string()),
            "versions of pycolmap, torch, kornia, open3d, pyrender, opencv, numpy",
            False,
        ),
        _f("weights", pa.list_(_FILE), "the network weight files the job's settings use, with their sha256", False),
        _f("config_sha256", pa.string(), "sha256 of the run's configuration (canonical JSON)", False),
        _f("start_time", pa.timestamp("us", tz="UTC"), "when the job started"),
        _f("end_time", pa.timestamp("us", tz="UTC"), "when the job ended"),
    ]
)

# table -> (path in dataset/, schema)
TABLES: dict[str, tuple[str, pa.Schema]] = {
    "queries": ("queries.parquet", QUERIES),
    "iterations": ("iterations.parquet", ITERATIONS),
    "pose_differences": ("pose_differences.parquet", POSE_DIFFERENCES),
    "provenance": ("provenance.parquet", PROVENANCE),
    "reference_poses": ("withheld/reference_poses.parquet", REFERENCE_POSES),
    "uncertainties": ("withheld/uncertainties.parquet", UNCERTAINTIES),
    "inliers": ("withheld/inliers.parquet", INLIERS),
    "dcre_points": ("withheld/dcre_points.parquet", DCRE_POINTS),
    "baselines": ("withheld/baselines.parquet", BASELINES),
}
# the only columns that differ between two reproducible runs (tests/test_resume.py)
TIME_COLUMNS = {"provenance": ("start_time", "end_time"), "iterations": ("seconds",)}

# the public release's files (in dataset/public/)
PUBLIC_MODEL = "public/model"  # COLMAP binary (and public/model_text/ with package.text_model)
PUBLIC_MODEL_TEXT = "public/model_text"
PUBLIC_DB_IMAGES = "public/db_images.txt"
PUBLIC_QUERIES = "public/queries_with_intrinsics.txt"
PUBLIC_THRESHOLDS = "public/thresholds.json"
MANIFEST = "manifest.json"
SNAKEMAKE_TIMESTAMP = ".snakemake_timestamp"  # the empty file Snakemake writes into a directory() output


def table_path(dataset: str | Path, name: str) -> Path:
    return Path(dataset) / TABLES[name][0]


def to_table(name: str, rows) -> pa.Table:
    """The table ``name`` from a list of row dicts (or a pandas DataFrame) with its schema: a missing
    column, or a value of the wrong type, is an error here, not in a reader."""
    schema = TABLES[name][1]
    if hasattr(rows, "to_dict"):
        rows = rows.to_dict("records")
    rows = list(rows)
    extra = {k for r in rows for k in r} - set(schema.names)
    if extra:
        raise ValueError(f"table {name}: columns not in its schema: {sorted(extra)}")
    cols = {f.name: [_none(r.get(f.name)) for r in rows] for f in schema}
    return pa.Table.from_pydict(cols, schema=schema)


def _none(v):
    """NaN (pandas' missing float) as null."""
    return None if isinstance(v, float) and v != v else v


def write_table(path: str | Path, table: pa.Table) -> None:
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def read_table(dataset: str | Path, name: str) -> pa.Table:
    """Table ``name`` of the packaged dataset folder ``dataset``, checked against its schema (column
    names, order and types): InputError naming the file and the difference."""
    path = table_path(dataset, name)
    return read_table_file(path, name)


def read_table_file(path: str | Path, name: str) -> pa.Table:
    schema = TABLES[name][1]
    if not Path(path).is_file():
        raise InputError(f"table {name!r} not found", path)
    try:
        t = pq.read_table(path)
    except (pa.ArrowException, OSError) as e:
        raise InputError(f"not a readable Parquet file ({e})", path) from None
    if t.schema.names != schema.names:
        missing = [n for n in schema.names if n not in t.schema.names]
        extra = [n for n in t.schema.names if n not in schema.names]
        raise InputError(
            f"columns differ from table {name!r}'s schema: missing {missing}, unexpected {extra}"
            + ("" if missing or extra else " (order)"),
            path,
        )
    for f in schema:
        got = t.schema.field(f.name)
        if not got.type.equals(f.type):
            raise InputError(f"column {f.name!r} is {got.type}, table {name!r}'s schema says {f.type}", path)
        if not f.nullable and t.column(f.name).null_count:
            raise InputError(f"column {f.name!r} has {t.column(f.name).null_count} null values (it may have none)", path)
    return t.cast(schema)  # the schema's field metadata (descriptions)


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while b := f.read(chunk):
            h.update(b)
    return h.hexdigest()


def sha256_tree(path: str | Path) -> str:
    """A folder's hash: sha256 of its files' ``relative/path\\0sha256\\n`` lines, sorted by path (a
    file's hash is :func:`sha256_file`), leaving out the empty marker Snakemake puts in a directory output."""
    root = Path(path)
    h = hashlib.sha256()
    for p in sorted(p for p in root.rglob("*") if p.is_file() and p.name != SNAKEMAKE_TIMESTAMP):
        h.update(f"{p.relative_to(root).as_posix()}\0{sha256_file(p)}\n".encode())
    return h.hexdigest()


def sha256_path(path: str | Path) -> str:
    return sha256_tree(path) if Path(path).is_dir() else sha256_file(path)


def describe(name: str) -> list[tuple[str, str, str]]:
    """(column, type, description) of table ``name`` (the README's tables)."""
    return [(f.name, str(f.type), f.metadata[b"description"].decode()) for f in TABLES[name][1]]
