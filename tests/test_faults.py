"""Fault injection (issue 21): each case makes one realistic fault in a fresh copy of the tiny preset, laid
out as a user's own dataset (``data/<case>/`` without ``ground_truth/``, config ``datasets: {<case>: {}}``),
and asserts its exact outcome: the exit code, the message and where it appears, the per-query status, and
which outputs exist afterwards.

A case is a function ``case(ds, cfg)`` that damages the dataset folder ``ds`` (and may add settings to
``cfg``, the config file's dict) and returns the message it expects. Its layer says what is run and
where the message must appear (:data:`LAYERS`). The workflow cases share one checkout and run only
``snakemake results/<case>/dataset_check.json --cores 1`` (seconds): no SfM, MVS or refinement. The
per-query cases call the library function the query's job runs (``refpose.refine.run_query``,
``refpose.baselines.register.run_query``, ``refpose.initial.initial_pose``) with the damaged input."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Callable

import pytest
import yaml

from refpose.package import export as pkg_export
from refpose.package import schema as pkg_schema
from tests.test_workflow import _COLLECT, _MESH_READERS, copy_checkout

REPO = Path(__file__).resolve().parents[1]

LAYERS = {
    "config": "the configuration check when the workflow starts (rules/common.smk): message in Snakemake's "
    "output, exit 1, nothing written for the dataset",
    "dag": "the dataset's plan while Snakemake builds its DAG (refpose.plan): \"dataset '<case>': <file>:<line>: "
    '..." in Snakemake\'s output, exit 1, no job runs (no results/<case>/, no logs/<case>/)',
    "check": "rule check_dataset (refpose.dataset.read_dataset): exit 1, the message in logs/<case>/check_dataset.log "
    "and in Snakemake's output (which names that log), no dataset_check.json",
    "ok": "check_dataset accepts the dataset: exit 0, dataset_check.json (with the expected counts) and nothing else "
    "written; the expected line in its log",
    "query": "one query's library function: the returned record's status and reason (no workflow run)",
}


@dataclass(frozen=True)
class Case:
    layer: str
    make: Callable  # (ds: Path, cfg: dict) -> the expected message (str); "ok": Accepted; "query": Outcome


@dataclass
class Outcome:
    """What a per-query case got and expects: the record's status and a substring of its reason."""

    record: dict
    status: str
    reason: str


@dataclass
class Accepted:
    """What an accepted dataset's check logs (a substring of check_dataset.log) and counts (a subset of
    dataset_check.json)."""

    log: str
    summary: dict


VALID = {"queries": 3, "db_images": 16, "queries_without_initialisation": []}  # the tiny preset's counts

CASES: dict[str, Case] = {}


def case(layer: str):
    assert layer in LAYERS

    def add(fn):
        CASES[fn.__name__] = Case(layer, fn)
        return fn

    return add


# --- editing the dataset's lists -----------------------------------------------------------------


def rel(ds: Path, file: str) -> str:
    """A list's path as the workflow names it (relative to the checkout)."""
    return f"data/{ds.name}/{file}"


def line_of(ds: Path, file: str, name: str) -> int:
    """The line number of the record of ``name`` in ``file``."""
    for n, line in enumerate((ds / file).read_text().splitlines(), start=1):
        if line.split()[:1] == [name]:
            return n
    raise AssertionError(f"{name} not in {file}")


def replace_line(ds: Path, file: str, name: str, new: str) -> int:
    """Replace the record of ``name`` in ``file`` with the line ``new``; its line number."""
    n = line_of(ds, file, name)
    lines = (ds / file).read_text().splitlines()
    lines[n - 1] = new
    (ds / file).write_text("\n".join(lines) + "\n")
    return n


def edit_fields(ds: Path, file: str, name: str, edit) -> int:
    """Apply ``edit`` to the fields of the record of ``name``; its line number."""
    fields = (ds / file).read_text().splitlines()[line_of(ds, file, name) - 1].split()
    return replace_line(ds, file, name, " ".join(edit(fields)))


def append(ds: Path, file: str, line: str) -> int:
    """Append ``line`` to ``file``; its line number."""
    text = (ds / file).read_text()
    (ds / file).write_text(text + ("" if text.endswith("\n") else "\n") + line + "\n")
    return len((ds / file).read_text().splitlines())


def remove_line(ds: Path, file: str, name: str) -> None:
    lines = (ds / file).read_text().splitlines(True)
    (ds / file).write_text("".join(line for line in lines if line.split()[:1] != [name]))


def rename_query(ds: Path, old: str, new: str) -> int:
    """Rename a query in every list and its image file; its line in queries_with_intrinsics.txt."""
    for f in ("queries_with_intrinsics.txt", "day_night_pairs.txt", "initial_poses.txt"):
        p = ds / f
        p.write_text(
            "\n".join(" ".join(new if x == old else x for x in line.split(" ")) for line in p.read_text().splitlines()) + "\n"
        )
    src, dst = ds / "images" / old, ds / "images" / new
    if "/" in new and not new.startswith("/") and ".." not in new:
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(src, dst)
    return line_of(ds, Q, new)


Q = "queries_with_intrinsics.txt"
Q1 = "query/night/0001.jpg"  # paired with extra/day/0001.jpg
Q3 = "query/night/0003.jpg"  # the query with a given initial pose (no day photo)
DB1 = "db/0001.jpg"
IDENTITY = {"qvec": [1.0, 0.0, 0.0, 0.0], "tvec": [0.0, 0.0, 0.0]}  # a pose record (refpose.poses.Pose.to_record)


# --- config: before anything runs ----------------------------------------------------------------


@case("config")
def config_unknown_dataset_key(ds, cfg):
    cfg["datasets"][ds.name] = {"allow_symlink": True}
    return f"unknown key 'allow_symlink' in datasets.{ds.name} (did you mean 'allow_symlinks'?)"


@case("config")
def config_misspelled_stage_key(ds, cfg):
    cfg["refine"] = {"num_iteration": 3}
    return "unknown key 'num_iteration' in refine (did you mean 'num_iterations'?)"


@case("config")
def config_nan_number(ds, cfg):
    cfg["refine"] = {"ransac_max_error_px": float("nan")}
    return "refine.ransac_max_error_px: nan is not a finite number"


@case("config")
def config_d2net_without_weights(ds, cfg):
    cfg["refine"] = {"features": "d2net"}
    return (
        "invalid configuration: refine.d2net_weights: D2-Net weights not set, but refine.features and "
        "baselines.learned_features (null: refine.features) are 'd2net'"
    )


@case("config")
def config_learned_baseline_d2net_without_weights(ds, cfg):
    cfg["baselines"] = {"learned_features": "d2net"}
    return "invalid configuration: refine.d2net_weights: D2-Net weights not set, but baselines.learned_features is 'd2net'"


# --- the plan: while Snakemake builds its DAG ----------------------------------------------------


@case("dag")
def dataset_folder_missing(ds, cfg):
    shutil.rmtree(ds)
    return f"dataset '{ds.name}': folder data/{ds.name}/ not found"


@case("dag")
def queries_file_missing(ds, cfg):
    (ds / Q).unlink()
    return f"dataset '{ds.name}': data/{ds.name}: required file {Q} is missing"


@case("dag")
def db_list_empty(ds, cfg):
    """An empty database list would let COLMAP take every image in the folder, the queries included."""
    (ds / "db_images.txt").write_text("# no images\n\n")
    return f"{rel(ds, 'db_images.txt')}: lists no image (blank and comment lines only)"


@case("dag")
def db_duplicate_name(ds, cfg):
    n = append(ds, "db_images.txt", DB1)
    return f"{rel(ds, 'db_images.txt')}:{n}: duplicate image name '{DB1}' (first on line {line_of(ds, 'db_images.txt', DB1)})"


@case("dag")
def query_listed_twice(ds, cfg):
    first = line_of(ds, Q, Q1)
    n = append(ds, Q, (ds / Q).read_text().splitlines()[first - 1])
    return f"{rel(ds, Q)}:{n}: duplicate image name '{Q1}' (first on line {first})"


@case("dag")
def pair_query_listed_twice(ds, cfg):
    first = line_of(ds, "day_night_pairs.txt", Q1)
    n = append(ds, "day_night_pairs.txt", f"{Q1} extra/day/0002.jpg")
    return f"{rel(ds, 'day_night_pairs.txt')}:{n}: duplicate image name '{Q1}' (first on line {first})"


@case("dag")
def query_too_few_fields(ds, cfg):
    n = replace_line(ds, Q, Q1, f"{Q1} SIMPLE_RADIAL 800 600")
    return f"{rel(ds, Q)}:{n}: expected at least 5 fields 'name MODEL width height params…', got 4"


@case("dag")
def query_size_not_integer(ds, cfg):
    n = edit_fields(ds, Q, Q1, lambda f: f[:2] + ["800.5"] + f[3:])
    return f"{rel(ds, Q)}:{n}: image size '800.5' x '600' is not two integers"


@case("dag")
def query_param_not_a_number(ds, cfg):
    n = edit_fields(ds, Q, Q1, lambda f: f[:4] + ["f603"] + f[5:])
    return f"{rel(ds, Q)}:{n}: camera parameters: 'f603' is not a number"


@case("dag")
def query_param_nan(ds, cfg):
    n = edit_fields(ds, Q, Q1, lambda f: f[:7] + ["nan"])
    return f"{rel(ds, Q)}:{n}: camera parameters: 'nan' is not finite"


@case("dag")
def query_param_inf(ds, cfg):
    n = edit_fields(ds, Q, Q1, lambda f: f[:4] + ["inf"] + f[5:])
    return f"{rel(ds, Q)}:{n}: camera parameters: 'inf' is not finite"


@case("dag")
def query_name_with_space(ds, cfg):
    """A space in a name shifts every field: the message says so, not that the size is wrong."""
    n = edit_fields(ds, Q, Q1, lambda f: ["query/night/my", "photo.jpg"] + f[1:])
    return f"{rel(ds, Q)}:{n}: 'photo.jpg' is not a camera model name"


@case("dag")
def initial_pose_not_unit_quaternion(ds, cfg):
    n = edit_fields(ds, "initial_poses.txt", Q3, lambda f: [f[0], "1", "1", "0", "0"] + f[5:])
    return f"{rel(ds, 'initial_poses.txt')}:{n}: quaternion (1, 1, 0, 0) is not a unit quaternion (norm 1.41421)"


@case("dag")
def initial_pose_nan(ds, cfg):
    n = edit_fields(ds, "initial_poses.txt", Q3, lambda f: f[:5] + ["nan"] + f[6:])
    return f"{rel(ds, 'initial_poses.txt')}:{n}: pose: 'nan' is not finite"


@case("dag")
def initial_pose_too_few_fields(ds, cfg):
    n = edit_fields(ds, "initial_poses.txt", Q3, lambda f: f[:7])
    return f"{rel(ds, 'initial_poses.txt')}:{n}: expected 8 fields 'name qw qx qy qz tx ty tz', got 7"


@case("dag")
def pair_too_many_fields(ds, cfg):
    n = edit_fields(ds, "day_night_pairs.txt", Q1, lambda f: f + ["extra/day/0002.jpg"])
    return f"{rel(ds, 'day_night_pairs.txt')}:{n}: expected 2 fields 'night_query day_image', got 3"


@case("dag")
def list_not_utf8(ds, cfg):
    (ds / "extra_day_images.txt").write_bytes(b"# caf\xe9\nextra/day/0001.jpg\n")
    return f"{rel(ds, 'extra_day_images.txt')}: not a UTF-8 text file (invalid continuation byte at byte 5)"


@case("dag")
def name_with_braces(ds, cfg):
    n = rename_query(ds, Q1, "query/night/{0001}.jpg")
    return f"{rel(ds, Q)}:{n}: image name 'query/night/{{0001}}.jpg' contains '{{' or '}}', which Snakemake reads as a wildcard"


@case("dag")
def name_with_double_underscore(ds, cfg):
    n = rename_query(ds, Q1, "query/night/a__0001.jpg")
    return f"{rel(ds, Q)}:{n}: image name 'query/night/a__0001.jpg' contains '__', which is reserved for '/' in wildcards"


@case("dag")
def name_component_starting_with_underscore(ds, cfg):
    n = rename_query(ds, Q1, "query/_night/0001.jpg")
    return f"{rel(ds, Q)}:{n}: image name 'query/_night/0001.jpg' has a path component that starts or ends with '_'"


@case("dag")
def name_too_long(ds, cfg):
    name = "query/night/" + "n" * 240 + ".jpg"
    n = rename_query(ds, Q1, name)
    return f"{rel(ds, Q)}:{n}: image name {name[:40]!r}... is 258 bytes as a file name, more than 239"


@case("dag")
def name_with_dotdot(ds, cfg):
    n = rename_query(ds, Q1, "query/../../../secret.jpg")
    return f"{rel(ds, Q)}:{n}: image name 'query/../../../secret.jpg' must be a relative path inside images/ using '/'"


@case("dag")
def name_absolute(ds, cfg):
    n = replace_line(ds, "db_images.txt", DB1, "/etc/passwd")
    return f"{rel(ds, 'db_images.txt')}:{n}: image name '/etc/passwd' must be a relative path inside images/ using '/'"


@case("dag")
def name_with_backslash(ds, cfg):
    n = replace_line(ds, "extra_day_images.txt", "extra/day/0001.jpg", "extra\\day\\0001.jpg")
    return f"{rel(ds, 'extra_day_images.txt')}:{n}: image name 'extra\\\\day\\\\0001.jpg' must be a relative path inside images/"


@case("dag")
def symlink_out_of_the_dataset(ds, cfg):
    """A listed image that is a link to a file outside data/<case>/ is refused (by default)."""
    outside = ds.parent.parent / "outside" / ds.name / "0001.jpg"
    outside.parent.mkdir(parents=True, exist_ok=True)
    shutil.move(ds / "images" / DB1, outside)
    (ds / "images" / DB1).symlink_to(outside)
    n = line_of(ds, "db_images.txt", DB1)
    return (
        f"{rel(ds, 'db_images.txt')}:{n}: images/{DB1} is a symbolic link to {outside}, outside data/{ds.name}/ "
        f"(set datasets.{ds.name}.allow_symlinks: true to allow it)"
    )


# --- rule check_dataset ----------------------------------------------------------------------------


@case("check")
def db_image_missing(ds, cfg):
    (ds / "images" / "db" / "0003.jpg").unlink()
    n = line_of(ds, "db_images.txt", "db/0003.jpg")
    return f"{rel(ds, 'db_images.txt')}:{n}: image 'db/0003.jpg' not found at data/{ds.name}/images/db/0003.jpg"


@case("check")
def db_list_names_unknown_image(ds, cfg):
    n = append(ds, "db_images.txt", "db/9999.jpg")
    return f"{rel(ds, 'db_images.txt')}:{n}: image 'db/9999.jpg' not found at data/{ds.name}/images/db/9999.jpg"


@case("check")
def day_photo_missing(ds, cfg):
    """A day photo outside the model's lists (localized on its own) whose file is missing."""
    day = "extra/day/0002.jpg"
    remove_line(ds, "extra_day_images.txt", day)
    (ds / "images" / day).unlink()
    n = line_of(ds, "day_night_pairs.txt", "query/night/0002.jpg")
    return f"{rel(ds, 'day_night_pairs.txt')}:{n}: image '{day}' not found at data/{ds.name}/images/{day}"


@case("check")
def pair_night_query_not_in_queries(ds, cfg):
    n = append(ds, "day_night_pairs.txt", "query/night/0009.jpg extra/day/0001.jpg")
    return f"{rel(ds, 'day_night_pairs.txt')}:{n}: night query 'query/night/0009.jpg' is not in {Q}"


@case("check")
def pair_day_image_is_a_query(ds, cfg):
    n = edit_fields(ds, "day_night_pairs.txt", Q1, lambda f: [f[0], "query/night/0003.jpg"])
    return f"{rel(ds, 'day_night_pairs.txt')}:{n}: day image 'query/night/0003.jpg' is a night query"


@case("check")
def initial_pose_for_unknown_query(ds, cfg):
    line = (ds / "initial_poses.txt").read_text().splitlines()[line_of(ds, "initial_poses.txt", Q3) - 1]
    n = append(ds, "initial_poses.txt", line.replace(Q3, "query/night/0009.jpg"))
    return f"{rel(ds, 'initial_poses.txt')}:{n}: initial pose for 'query/night/0009.jpg', which is not in {Q}"


@case("check")
def unknown_camera_model(ds, cfg):
    n = edit_fields(ds, Q, Q1, lambda f: [f[0], "SIMPLE_RADIALL"] + f[2:])
    return f"{rel(ds, Q)}:{n}: image '{Q1}': unknown camera model 'SIMPLE_RADIALL'; known: "


@case("check")
def wrong_parameter_count(ds, cfg):
    n = edit_fields(ds, Q, Q1, lambda f: f[:7])
    return f"{rel(ds, Q)}:{n}: image '{Q1}': camera model SIMPLE_RADIAL takes 4 parameters (f, cx, cy, k), got 3"


@case("check")
def focal_length_zero(ds, cfg):
    n = edit_fields(ds, Q, Q1, lambda f: f[:4] + ["0"] + f[5:])
    return f"{rel(ds, Q)}:{n}: image '{Q1}': focal length must be > 0, got f = 0 (camera model SIMPLE_RADIAL)"


@case("check")
def focal_length_negative_in_db_intrinsics(ds, cfg):
    n = edit_fields(ds, "db_intrinsics.txt", DB1, lambda f: f[:4] + ["-544"] + f[5:])
    return f"{rel(ds, 'db_intrinsics.txt')}:{n}: image '{DB1}': focal length must be > 0, got f = -544"


@case("check")
def principal_point_far_outside(ds, cfg):
    n = edit_fields(ds, Q, Q1, lambda f: f[:5] + ["8000"] + f[6:])
    return (
        f"{rel(ds, Q)}:{n}: image '{Q1}': principal point cx = 8000 is far outside the image: it must lie within "
        "[-0.5, 1.5] × the image width (-400 .. 1200 px; image 800x600)"
    )


@case("check")
def negative_image_size(ds, cfg):
    n = edit_fields(ds, Q, Q1, lambda f: f[:2] + ["-800"] + f[3:])
    return f"{rel(ds, Q)}:{n}: image '{Q1}': image size must be positive, got -800x600"


@case("check")
def scale_reference_not_a_number(ds, cfg):
    n = edit_fields(ds, "scale_reference.txt", DB1, lambda f: f[:2] + ["1,2"] + f[3:])
    return f"{rel(ds, 'scale_reference.txt')}:{n}: camera centre: '1,2' is not a number"


@case("check")
def intrinsics_for_unknown_image(ds, cfg):
    line = (ds / "db_intrinsics.txt").read_text().splitlines()[line_of(ds, "db_intrinsics.txt", DB1) - 1]
    n = append(ds, "db_intrinsics.txt", line.replace(DB1, "db/9999.jpg"))
    return (
        f"{rel(ds, 'db_intrinsics.txt')}:{n}: intrinsics for 'db/9999.jpg', which is not a database, extra, "
        "sequence or paired day image"
    )


@case("check")
def truncated_db_image(ds, cfg):
    p = ds / "images" / DB1
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    n = line_of(ds, "db_images.txt", DB1)
    return f"{rel(ds, 'db_images.txt')}:{n}: image '{DB1}': image is truncated or corrupt ("


@case("check")
def zero_byte_db_image(ds, cfg):
    (ds / "images" / DB1).write_bytes(b"")
    n = line_of(ds, "db_images.txt", DB1)
    return f"{rel(ds, 'db_images.txt')}:{n}: image '{DB1}': image file is empty (0 bytes) (a model image: replace it or remove its line)"


@case("check")
def db_image_not_an_image(ds, cfg):
    (ds / "images" / "sequences" / "seq01" / "0002.jpg").write_text("<html>404 Not Found</html>\n")
    n = line_of(ds, "sequences.txt", "sequences/seq01/0002.jpg")
    return f"{rel(ds, 'sequences.txt')}:{n}: image 'sequences/seq01/0002.jpg': not an image file (unknown format)"


@case("check")
def db_image_size_differs_from_its_intrinsics(ds, cfg):
    from refpose import io

    img = io.read_image(ds / "images" / DB1)
    io.write_image(ds / "images" / DB1, img[::2, ::2].copy())
    n = line_of(ds, "db_intrinsics.txt", DB1)
    return f"{rel(ds, 'db_intrinsics.txt')}:{n}: image '{DB1}' is 320x240 but its line says 640x480"


# --- accepted by check_dataset ---------------------------------------------------------------------


@case("ok")
def byte_order_mark_at_the_start_of_lists(ds, cfg):
    """A UTF-8 byte-order mark (Windows editors) is no field."""
    for f in (Q, "db_images.txt", "initial_poses.txt"):
        (ds / f).write_bytes(b"\xef\xbb\xbf" + (ds / f).read_bytes())
    return Accepted("INFO [dataset] queries: 3", VALID)


@case("ok")
def symlink_out_of_the_dataset_allowed(ds, cfg):
    """With allow_symlinks, a listed image linked from outside data/<case>/ is followed."""
    outside = ds.parent.parent / "outside" / ds.name / "0001.jpg"
    outside.parent.mkdir(parents=True, exist_ok=True)
    shutil.move(ds / "images" / DB1, outside)
    (ds / "images" / DB1).symlink_to(outside)
    cfg["datasets"][ds.name] = {"allow_symlinks": True}
    return Accepted("INFO [dataset] db_images: 16", VALID)


@case("ok")
def query_without_initialisation(ds, cfg):
    """A query with neither a given pose nor a day photo is skipped later (its own record), not an error."""
    remove_line(ds, "initial_poses.txt", Q3)
    return Accepted(
        "WARNING [dataset] 1 queries have neither an initial pose nor a day photo; they will be skipped",
        {**VALID, "initial_poses": 0, "queries_without_initialisation": [Q3]},
    )


@case("ok")
def truncated_query_image(ds, cfg):
    """A bad query image fails its own query only (refine_truncated_query_image): no dataset error."""
    p = ds / "images" / Q1
    p.write_bytes(p.read_bytes()[:1000])
    return Accepted("INFO [dataset] queries: 3", VALID)


@case("ok")
def unrelated_file_in_images(ds, cfg):
    (ds / "images" / "notes.txt").write_text("not an image of the dataset\n")
    (ds / "images" / "query" / "night" / "0001.jpg.bak").write_bytes(b"")
    return Accepted("INFO [dataset] queries: 3", VALID)


# --- one query's job, through its library function ------------------------------------------------


def _query_camera(ds, name):
    from refpose import io

    return io.read_cameras(ds / Q)[name]


def _refine(ds, image, name=Q1, pose=True, mesh=None):
    """refpose.refine.run_query as rule refine_query calls it, before any mesh is needed (a bad image is
    found first; ``mesh``: a mesh file to try)."""
    from refpose import io
    from refpose.poses import Pose
    from refpose.refine import RefineConf, run_query

    init = None
    if pose:  # its given pose, or any: a bad image fails before the pose is used
        init = io.read_poses(ds / "initial_poses.txt").get(name, Pose.from_record(IDENTITY))
    conf = RefineConf.from_conf({"renderer": "raycast"})
    out, table, fig = run_query(name, image, _query_camera(ds, name), init, mesh or ds / "no_mesh.ply", conf)
    assert len(table) == 0 and fig.ndim == 3  # a failed query still writes its table and figure
    return out


@case("query")
def refine_truncated_query_image(ds, cfg):
    """refpose.refine.run_query (rule refine_query): a truncated query image fails that query, naming the file."""
    p = ds / "images" / Q1
    p.write_bytes(p.read_bytes()[:1000])
    return Outcome(_refine(ds, p), "failed", f"query image {p}: {p}: image could not be decoded (corrupt or not an image)")


@case("query")
def refine_zero_byte_query_image(ds, cfg):
    """refpose.refine.run_query: an empty query image file."""
    p = ds / "images" / Q1
    p.write_bytes(b"")
    return Outcome(_refine(ds, p), "failed", f"query image {p}: {p}: image file is empty (0 bytes)")


@case("query")
def refine_missing_query_image(ds, cfg):
    """refpose.refine.run_query: the query's image is not there (its job re-runs once it is)."""
    p = ds / "images" / Q1
    p.unlink()
    return Outcome(_refine(ds, p), "failed", f"query image {p}: {p}: image not found")


@case("query")
def refine_query_image_of_another_size(ds, cfg):
    """refpose.refine.run_query: the image disagrees with its line in queries_with_intrinsics.txt."""
    from refpose import io

    p = ds / "images" / Q1
    io.write_image(p, io.read_image(p)[::2, ::2].copy())
    return Outcome(_refine(ds, p), "failed", f"query image {p} is 400x300 but its intrinsics say 800x600")


@case("query")
def refine_without_initial_pose(ds, cfg):
    """refpose.refine.run_query: no initial pose: skipped, with the reason."""
    out = _refine(ds, ds / "images" / Q1, pose=False)
    return Outcome(out, "skipped", "no initial pose (neither given in initial_poses.txt nor from a day photo")


@case("query")
def refine_mesh_not_a_ply(ds, cfg):
    """refpose.refine.run_query: a mesh damaged after mvs_mesh checked it fails the query with the reason."""
    mesh = ds / "mesh.ply"
    mesh.write_bytes(os.urandom(4096))
    out = _refine(ds, ds / "images" / Q3, name=Q3, mesh=mesh)
    return Outcome(out, "failed", f"mesh {mesh} could not be used: not a PLY file (no 'ply ... end_header' header)")


@case("query")
def every_query_failed(ds, cfg):
    """refpose.refine.collect and check_some_accepted (rule refined_poses): a run in which every query
    fails alike (here: a mesh that is no PLY file) is an error naming the common reason, not exit 0."""
    from refpose import io
    from refpose.errors import RefposeError
    from refpose.refine import check_some_accepted, collect

    mesh = ds / "mesh.ply"
    mesh.write_bytes(os.urandom(4096))
    paths = []
    for q in io.read_camera_records(ds / Q):
        paths.append(ds / f"{q.replace('/', '__')}.json")
        io.write_json(paths[-1], _refine(ds, ds / "images" / q, name=q, mesh=mesh))
    poses, summary = collect(paths)
    assert summary["failed"] == 3 and summary["kept_initial"] == 3 and len(poses) == 3  # they keep their initial poses
    with pytest.raises(RefposeError) as err:
        check_some_accepted(summary)
    return Outcome(
        {"status": "error", "reason": str(err.value)},
        "error",
        f"no query was accepted (3 failed, 0 skipped); the most common reason: 'mesh {mesh} could not be used'",
    )


def _baseline(ds, initial: dict):
    """refpose.baselines.register.run_query as rule baseline_query calls it for the learned baseline, with
    a stand-in for the model (the query's day photo registered, nothing else) and the learned source's
    own reading of the query image (no network: the image is refused before features are extracted)."""
    from refpose.baselines import BaselineConf, acceptance
    from refpose.baselines.learned import LearnedSource
    from refpose.baselines.register import run_query

    def never(*a):
        raise AssertionError("the query's features were extracted from a bad image")

    source = LearnedSource.__new__(LearnedSource)
    source.features, source.extractor, source.matcher = "xfeat", never, never
    day = SimpleNamespace(name=initial["day"], image_id=1, has_pose=True, points2D=[])
    model = SimpleNamespace(images={}, find_image_with_name=lambda n: day if n == initial["day"] else None)
    return run_query(source, initial, ds / "images", model, BaselineConf(), acceptance({}))


def _initial_record(ds, name=Q1):
    from refpose import io

    cam = {k: v for k, v in io.read_camera_records(ds / Q)[name].items() if k != "line"}
    return {"query": name, "camera": cam, "day": "extra/day/0001.jpg", "status": "ok", "pose": IDENTITY}


@case("query")
def baseline_truncated_query_image(ds, cfg):
    """refpose.baselines.register.run_query (rule baseline_query, learned): a truncated query image fails
    that query's registration, naming the file."""
    p = ds / "images" / Q1
    p.write_bytes(p.read_bytes()[:1000])
    out = _baseline(ds, _initial_record(ds))
    assert out["candidates"] == [] and out["selection"].startswith("day photo extra/day/0001.jpg")
    return Outcome(out, "failed", f"query image: InputError: {p}: image could not be decoded")


@case("query")
def baseline_bad_camera_line(ds, cfg):
    """refpose.baselines.register.run_query: intrinsics that cannot make a camera fail that query only."""
    rec = _initial_record(ds)
    rec["camera"]["params"][0] = 0.0
    return Outcome(_baseline(ds, rec), "failed", "its line in queries_with_intrinsics.txt: focal length must be > 0, got f = 0")


@case("query")
def initial_pose_without_any_source(ds, cfg):
    """refpose.initial.initial_pose (rule initial_pose): a query with neither a given pose nor a day photo."""
    from refpose import io
    from refpose.initial import initial_pose, query_spec

    spec = query_spec(Q3, io.read_camera_records(ds / Q), [], {})
    return Outcome(initial_pose(spec), "skipped", "no initial pose in initial_poses.txt and no day photo in day_night_pairs.txt")


# --- the test ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def checkout(tmp_path_factory):
    """One fresh checkout (the repository's files) for every case; each case has its own dataset name."""
    return copy_checkout(tmp_path_factory.mktemp("faults") / "refpose")


def snakemake(cwd, *args, timeout=300):
    env = dict(os.environ, PYOPENGL_PLATFORM="egl", REFPOSE_SHADOW="")
    r = subprocess.run(
        [sys.executable, "-m", "snakemake", *args, "--cores", "1"],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    return r.returncode, r.stdout + r.stderr


def test_cases_are_many_and_cover_each_layer():
    assert len(CASES) >= 30
    assert {c.layer for c in CASES.values()} == set(LAYERS)


@pytest.mark.parametrize("name", list(CASES))
def test_fault(name, checkout, tiny_dataset, tmp_path):
    c = CASES[name]
    ds = checkout / "data" / name
    shutil.copytree(tiny_dataset, ds, symlinks=True, ignore=shutil.ignore_patterns("ground_truth", "scene.json", "preview.jpg"))
    cfg = {"dataset": name, "datasets": {name: {}}}
    expected = c.make(ds, cfg)
    if c.layer == "query":
        got = expected.record
        assert got["status"] == expected.status and expected.reason in got["reason"], got
        return
    cfg_path = tmp_path / "config.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    res, logs = checkout / "results" / name, checkout / "logs" / name
    rc, out = snakemake(checkout, f"results/{name}/dataset_check.json", "--configfile", str(cfg_path))
    if c.layer in ("config", "dag"):
        assert rc == 1 and expected in out, out[-3000:]
        assert "Traceback" not in out and "Exception" not in out.replace("WorkflowError", ""), out[-3000:]
        assert not res.exists() and not logs.exists()
    elif c.layer == "check":
        log = (logs / "check_dataset.log").read_text()
        assert rc == 1 and expected in log, log[-3000:]
        assert f"ERROR in rule check_dataset: {expected}" in out and f"logs/{name}/check_dataset.log" in out, out[-3000:]
        assert "Traceback" not in log, log
        assert not (res / "dataset_check.json").exists()
    else:
        log = (logs / "check_dataset.log").read_text()
        assert rc == 0, out[-3000:]
        assert expected.log in log, log
        check = json.loads((res / "dataset_check.json").read_text())
        assert {k: check[k] for k in expected.summary} == expected.summary, check
        assert sorted(p.name for p in res.iterdir()) == ["dataset_check.json"]  # nothing else ran


# --- a deleted output is rebuilt (issue 21, item 4) ---------------------------------------------------

DIRECTORY_OUTPUTS = (
    "mvs",
    "sfm/base",
    "sfm/extended",
    "sfm/reference",
    "baselines/model",
    "baselines/learned/model",
    *(
        f"dataset/{d}"
        for d in (pkg_schema.PUBLIC_MODEL, pkg_export.KAPTURE_MAPPING, pkg_export.KAPTURE_QUERY, pkg_export.COLMAP_QUERIES)
    ),
)  # the packaging's folder outputs: their names' one home is refpose.package
# the jobs that read the mesh, and the collections of the per-query results: as in the real run's check
READ_THE_MESH, COLLECT = _MESH_READERS, _COLLECT
# a deleted output (under results/<ds>/) -> the jobs the dry run then plans, by rule (None: all but the list checks)
AFTER_DELETING = {
    "refine/query__night__0001.jpg.json": {
        "refine_query": 1,
        "baseline_figure": 1,
        "uncertainty_query": 1,
        "dcre_points": 1,
        **COLLECT,
    },
    "mesh/mesh.ply": {"mvs_mesh": 1, **READ_THE_MESH, **COLLECT},
    "mesh/fused.ply": {"mvs_fuse": 1, "mvs_mesh": 1, **READ_THE_MESH, **COLLECT},
    "sfm/base": None,
}


def test_a_deleted_output_is_rebuilt_with_what_reads_it(checkout, tiny_dataset, tmp_path):
    """Snakemake checks only a target's producer for missing outputs: a deleted intermediate that no
    target names gave "Nothing to be done". On a stand-in results tree (every output of a complete run as
    a placeholder, marked up to date with ``snakemake --touch``: no job runs), deleting one query's
    refine/<query>.json, mesh.ply, fused.ply or sfm/base plans exactly the job that writes it and those
    that read it, directly or not. (tests/test_workflow.py checks the same on a real run's outputs.)"""
    from collections import Counter

    from tests.test_workflow import _rules_run

    name = "deleted_outputs"
    shutil.copytree(
        tiny_dataset, checkout / "data" / name, ignore=shutil.ignore_patterns("ground_truth", "scene.json", "preview.jpg")
    )
    cfg = tmp_path / "config.yaml"
    # one job per query, as the real run's check (the jobs a deleted output plans are each query's own)
    cfg.write_text(yaml.safe_dump({"dataset": name, "datasets": {name: {}}, "refine": {"group_size": 1}}))
    rc, out = snakemake(checkout, "-n", "--configfile", str(cfg))
    assert rc == 0, out[-3000:]
    fresh = Counter(_rules_run(out))
    rc, out = snakemake(checkout, "-n", "--summary", "--configfile", str(cfg))
    assert rc == 0, out[-3000:]
    res = checkout / "results" / name
    outputs = [line.split("\t")[0] for line in out.splitlines() if line.startswith(f"results/{name}/")]
    assert f"results/{name}/refine/query__night__0001.jpg.json" in outputs and len(outputs) > 50

    def make(rel_path):
        p = checkout / rel_path
        if rel_path.removeprefix(f"results/{name}/") in DIRECTORY_OUTPUTS:
            p.mkdir(parents=True, exist_ok=True)
            (p / "placeholder").write_text("x\n")
        else:
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text("x\n")

    def touch():
        rc, out = snakemake(checkout, "--touch", "--configfile", str(cfg))
        assert rc == 0, out[-3000:]

    for f in outputs:
        make(f)
    touch()
    rc, out = snakemake(checkout, "-n", "--configfile", str(cfg))
    assert rc == 0 and "Nothing to be done" in out, out[-3000:]
    for deleted, expected in AFTER_DELETING.items():
        p = res / deleted
        shutil.rmtree(p) if p.is_dir() else p.unlink()
        rc, out = snakemake(checkout, "-n", "--configfile", str(cfg))
        assert rc == 0, out[-3000:]
        if expected is None:
            expected = fresh - Counter({"check_dataset": 1, "scene_difficulty": 1})
        assert Counter(_rules_run(out)) == Counter(expected), (deleted, out[-3000:])
        make(f"results/{name}/{deleted}")
        touch()


# --- a bad mesh.ply in the workflow (issue 21) --------------------------------------------------------


def _sphere():
    import numpy as np
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_sphere(5.0, 20)
    m.vertex_colors = o3d.utility.Vector3dVector(np.full((len(m.vertices), 3), 0.5))
    return m


def _write_mesh(path, mesh):
    import open3d as o3d

    assert o3d.io.write_triangle_mesh(str(path), mesh)


def truncated_mesh(path):
    _write_mesh(path, _sphere())
    path.write_bytes(path.read_bytes()[: path.stat().st_size * 3 // 4])
    return r"truncated or corrupt: its header declares \d+ faces, \d+ could be read"


def mesh_without_faces(path):
    import numpy as np
    import open3d as o3d

    m = _sphere()
    m.triangles = o3d.utility.Vector3iVector(np.zeros((0, 3), np.int32))
    _write_mesh(path, m)
    return r"the mesh has no faces \(nothing to render\)"


def mesh_with_nan_vertices(path):
    import numpy as np
    import open3d as o3d

    m = _sphere()
    V = np.asarray(m.vertices).copy()
    V[10:20] = np.nan
    m.vertices = o3d.utility.Vector3dVector(V)
    _write_mesh(path, m)
    return rf"10 of {len(V)} vertices have a non-finite coordinate \(first: vertex 10, \[nan, nan, nan\]\)"


@pytest.mark.parametrize("damage", [truncated_mesh, mesh_without_faces, mesh_with_nan_vertices], ids=lambda f: f.__name__)
def test_a_bad_mesh_fails_what_reads_it_naming_the_file(damage, checkout, tiny_dataset, tmp_path):
    """A ``results/<ds>/mesh/mesh.ply`` replaced or damaged after rule mvs_mesh checked it (which would
    refuse to write such a mesh: test_mvs.py) reaches the jobs that read it: each refinement (refine_query,
    and refine_compare of the uncertainty) fails its query with the reason, naming the file; the
    collections then stop the run with the common cause (refpose.refine.check_some_accepted), and
    dcre_points, which renders the mesh at the query's pose, stops with the file and what is wrong. On a
    stand-in results tree of one query (every upstream output a placeholder, marked up to date with
    ``snakemake --touch``; real: the dataset, the query's initial-pose record and the bad mesh): no SfM, no MVS."""
    import re
    from collections import Counter

    from refpose import io
    from refpose.initial import initial_pose, query_spec
    from refpose.names import to_wildcard
    from tests.test_workflow import _rules_run

    name = f"bad_{damage.__name__}"
    ds = checkout / "data" / name
    shutil.copytree(tiny_dataset, ds, ignore=shutil.ignore_patterns("ground_truth", "scene.json", "preview.jpg"))
    for q in (Q1, "query/night/0002.jpg"):  # one query: Q3, with its given initial pose (no day photo)
        remove_line(ds, Q, q)
        remove_line(ds, "day_night_pairs.txt", q)
    cfg = tmp_path / "config.yaml"  # the vertex-coloured mesh.ply is what the refinement renders, one job per query
    cfg.write_text(
        yaml.safe_dump({"dataset": name, "datasets": {name: {}}, "mvs": {"texture": False}, "refine": {"group_size": 1}})
    )
    res, q = checkout / "results" / name, to_wildcard(Q3)
    targets = [
        f"results/{name}/refined_poses.txt",
        f"results/{name}/compare/refined_poses.txt",
        f"results/{name}/evaluation/dcre/{q}.parquet",
    ]
    rc, out = snakemake(checkout, *targets, "-n", "--summary", "--configfile", str(cfg))
    assert rc == 0, out[-3000:]
    for f in (line.split("\t")[0] for line in out.splitlines() if line.startswith(f"results/{name}/")):
        p = checkout / f
        if f.removeprefix(f"results/{name}/") in DIRECTORY_OUTPUTS:
            (p / "placeholder").parent.mkdir(parents=True, exist_ok=True)
            (p / "placeholder").write_text("x\n")
        else:
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text("x\n")
    rc, out = snakemake(checkout, *targets, "--touch", "--configfile", str(cfg))
    assert rc == 0, out[-3000:]
    spec = query_spec(Q3, io.read_camera_records(ds / Q), [], io.read_poses(ds / "initial_poses.txt"))
    io.write_json(res / "initial" / f"{q}.json", initial_pose(spec))
    mesh = f"results/{name}/mesh/mesh.ply"
    problem = damage(checkout / mesh)

    rc, out = snakemake(checkout, *targets, "--keep-going", "--configfile", str(cfg))
    assert rc == 1, out[-3000:]
    ran = Counter(_rules_run(out))
    assert ran == Counter(["refine_query", "refine_compare", "refined_poses", "compare_poses", "dcre_points"]), ran
    for record in (res / "refine" / f"{q}.json", res / "compare" / "refine" / f"{q}.json"):
        rec = json.loads(record.read_text())
        assert rec["status"] == "failed" and re.match(rf"mesh {mesh} could not be used: {problem}", rec["reason"]), rec
    for rule in ("refined_poses", "compare_poses"):
        assert re.search(
            rf"ERROR in rule {rule}: no query was accepted \(1 failed, 0 skipped\); the most common reason: 'mesh {mesh} could not be used",
            out,
        ), out[-3000:]
    assert re.search(rf"ERROR in rule dcre_points: {mesh}: {problem}", out), out[-3000:]
    assert not (res / "refined_poses.txt").exists() and not (res / "evaluation" / "dcre" / f"{q}.parquet").exists()
    for log in ("refine", "compare", "evaluation/dcre"):
        text = (checkout / "logs" / name / log / f"{q}.log").read_text()
        assert "Traceback" not in text and mesh in text, text
