"""Two fresh runs give the same outputs (issue 19), also when the second is killed with kill -9 and
resumed (issue 21).

The tiny preset is laid out as a user's dataset (``data/resume/``, no ground truth) in two fresh copies
of the repository, and built as far as the packaged tables (:data:`TARGETS`: ``refined_poses.txt`` and
every table of rule ``package``) with cheap settings (:data:`CHEAP`) and ``reproducible: true`` (a user's
dataset is not reproducible by default: refpose.reproducible). The first copy runs uninterrupted. The
second runs from nothing too, is killed (SIGKILL to Snakemake's whole process group, its jobs included)
while ``mvs_depth`` runs, resumed as ``make demo`` resumes (``python -m refpose.smk unlock-stale``, then
``snakemake --rerun-incomplete``), killed again while ``refine_query`` runs, and resumed to the end.

Compared: every file under ``results/resume/``, byte for byte; a JSON file after dropping
:data:`TIME_FIELDS` at any depth, a Parquet table after dropping the columns of the same names and
refpose.package.schema.TIME_COLUMNS. With ``reproducible: false`` the SfM models already differ (COLMAP's
mapper and bundle adjustment are not deterministic on several threads; its extraction and matching are,
as refpose runs them), and the Poisson mesh with them (docs/determinism.md).

A temporary file of an interrupted atomic write (refpose.io.atomic_path: ``.<name>.<random>.tmp<suffix>``
beside its target, never read under any other name) is not an output; Snakemake deletes an incomplete
job's outputs (``mvs/``, a directory written view by view) before it reruns the job, which is why the
resume needs ``--rerun-incomplete`` (``make demo`` passes it). The jobs run without a shadow directory, as
a user's run does (``REFPOSE_SHADOW`` unset)."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
import yaml

from refpose import io
from refpose.names import to_wildcard
from refpose.package.schema import TABLES
from refpose.package.schema import TIME_COLUMNS as SCHEMA_TIME_COLUMNS
from tests.test_workflow import _rules_run, copy_checkout

DS = "resume"
TARGETS = [f"results/{DS}/refined_poses.txt"] + [
    f"results/{DS}/dataset/{TABLES[t][0]}"
    for t in TABLES
    if t != "provenance"  # rule package's tables
]
# a cheap mesh, refinement and uncertainty: the test is about what the runs write, not about accuracy
CHEAP = {
    "reproducible": True,
    "mvs": {"max_image_size": 256, "coarse_planes": 48, "poisson_depth": 8},
    "refine": {"num_iterations": 2, "fallback_features": None, "group_size": 1},  # killed between two queries' jobs
    "uncertainty": {"draws": 5, "first_order_samples": 100, "monte_carlo_runs": 5, "compare_features": None},
}
# the JSON keys that hold measured times (seconds), at any depth, and the table columns of these names:
# with schema.TIME_COLUMNS the only fields allowed to differ
TIME_FIELDS = frozenset({"seconds", "seconds_per_view", "seconds_per_iteration", "seconds_real_features"})
TABLE_TIME_COLUMNS = TIME_FIELDS.union(*SCHEMA_TIME_COLUMNS.values())
TEMPORARY = re.compile(r"^\..+\.[A-Za-z0-9_]+\.tmp(\.\w+)?$")  # refpose.io.atomic_path's temporary files


def without_time(value):
    """``value`` (a parsed JSON document) without the keys in :data:`TIME_FIELDS`, at any depth."""
    if isinstance(value, dict):
        return {k: without_time(v) for k, v in value.items() if k not in TIME_FIELDS}
    if isinstance(value, list):
        return [without_time(v) for v in value]
    return value


def differences(ref: Path, got: Path, names=("the uninterrupted run", "the resumed run")) -> list[str]:
    """What differs between the two result trees: files only in one, files whose bytes differ (JSON: whose
    content without :data:`TIME_FIELDS` differs). Temporary files of interrupted atomic writes are skipped."""

    def files(root):
        return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file() and not TEMPORARY.match(p.name)}

    a, b = files(ref), files(got)
    out = [f"only in {names[0]}: {f}" for f in sorted(a - b)]
    out += [f"only in {names[1]}: {f}" for f in sorted(b - a)]
    for f in sorted(a & b):
        x, y = (ref / f).read_bytes(), (got / f).read_bytes()
        if x == y:
            continue
        if f.endswith(".json") and without_time(json.loads(x)) == without_time(json.loads(y)):
            continue
        if f.endswith(".parquet") and _table_without_time(ref / f).equals(_table_without_time(got / f)):
            continue
        out.append(f"differs: {f}")
    return out


def _table_without_time(path: Path):
    import pyarrow.parquet as pq

    t = pq.read_table(path)
    return t.drop_columns([c for c in t.column_names if c in TABLE_TIME_COLUMNS])


def test_differences_drop_time_fields_only(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for root, sec, n in ((a, 1.5, 3), (b, 2.5, 3)):
        (root / "refine").mkdir(parents=True)
        (root / "refine" / "q.json").write_text(json.dumps({"n": n, "iterations": [{"seconds": {"total": sec}}]}))
        (root / "poses.txt").write_text("q 1 0 0 0 0 0 0\n")
    (b / "refine" / ".q.json.k3j_x9.tmp.json").write_text("{")  # an interrupted write's temporary file
    assert differences(a, b) == []
    (b / "refine" / "q.json").write_text(json.dumps({"n": 4, "iterations": [{"seconds": {"total": 1.5}}]}))
    (b / "poses.txt").write_text("q 1 0 0 0 0 0 1\n")
    (b / "extra.txt").write_text("")
    assert differences(a, b) == ["only in the resumed run: extra.txt", "differs: poses.txt", "differs: refine/q.json"]


def test_differences_drop_time_columns_of_tables_only(tmp_path):
    import pandas as pd

    a, b = tmp_path / "a", tmp_path / "b"
    for root, sec in ((a, [1.5, 2.0]), (b, [2.5, 0.5])):
        root.mkdir()
        pd.DataFrame({"query": ["q", "r"], "inliers": [10, 20], "seconds": sec}).to_parquet(root / "t.parquet")
    assert differences(a, b) == []
    pd.DataFrame({"query": ["q", "r"], "inliers": [10, 21], "seconds": [1.5, 2.0]}).to_parquet(b / "t.parquet")
    assert differences(a, b) == ["differs: t.parquet"]


# --- the run -----------------------------------------------------------------------------------------


def _env():
    return dict(os.environ, PYOPENGL_PLATFORM="egl", REFPOSE_SHADOW="")


def _args(cfg, *extra):
    return [sys.executable, "-m", "snakemake", *TARGETS, "--cores", "2", "--configfile", str(cfg), *extra]


def snakemake(cwd, cfg, *extra, timeout=1800):
    r = subprocess.run(_args(cfg, *extra), cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout)
    return r.returncode, r.stdout + r.stderr


def run_and_kill(cwd, cfg, running, what, *extra, timeout=1800) -> float:
    """Start Snakemake in a new session (its own process group), wait until ``running()`` says the job to
    interrupt is at work, then SIGKILL the whole group and wait until no process of the run is left (script
    jobs included: refpose.smk.live_snakemake). Returns the seconds until the kill."""
    from refpose.smk import live_snakemake

    log = open(cwd.parent / f"killed_in_{what}.log", "w")
    p = subprocess.Popen(_args(cfg, *extra), cwd=cwd, env=_env(), stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    t0 = time.monotonic()
    try:
        while not running():
            if p.poll() is not None:
                pytest.fail(
                    f"the run ended (exit {p.returncode}) before {what} was seen running: {cwd.parent}/killed_in_{what}.log"
                )
            if time.monotonic() - t0 > timeout:
                pytest.fail(f"{what} not seen running after {timeout} s")
            time.sleep(0.2)
        killed_after = time.monotonic() - t0
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
        log.close()
    for _ in range(100):
        if not live_snakemake(cwd):
            break
        time.sleep(0.1)
    assert not live_snakemake(cwd), "a job of the killed run outlived the kill"
    return killed_after


def unlock_stale(cwd):
    """What ``make demo`` does first: ``python -m refpose.smk unlock-stale`` finds the killed run's lock."""
    assert any((cwd / ".snakemake" / "locks").iterdir()), "the kill left no lock (was the run killed at all?)"
    snake = Path(sys.executable).parent / "snakemake"
    r = subprocess.run(
        [sys.executable, "-m", "refpose.smk", "unlock-stale", "--snakemake", str(snake)],
        cwd=cwd,
        env=_env(),
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0 and "[demo] stale lock in .snakemake/locks/" in r.stdout, r.stdout + r.stderr


def refused_as_incomplete(cwd, cfg, path):
    """A plain (dry) run refuses to go on with ``path``, an output the killed job left behind: why ``make
    demo`` passes ``--rerun-incomplete``."""
    rc, out = snakemake(cwd, cfg, "-n")
    assert rc != 0 and "IncompleteFilesException" in out and path in out, out[-3000:]


def fresh_copy(root: Path, tiny_dataset: Path) -> tuple[Path, Path]:
    """A fresh checkout under ``root`` with the tiny preset as the user's dataset ``data/resume/``, and its
    config file (:data:`CHEAP`)."""
    checkout = copy_checkout(root / "refpose")
    shutil.copytree(
        tiny_dataset, checkout / "data" / DS, ignore=shutil.ignore_patterns("ground_truth", "scene.json", "preview.jpg")
    )
    cfg = checkout / "resume.yaml"
    cfg.write_text(yaml.safe_dump({"dataset": DS, "datasets": {DS: {}}, **CHEAP}))
    return checkout, cfg


@pytest.mark.slow
def test_two_fresh_runs_the_second_killed_twice_and_resumed_give_the_same_outputs(tmp_path_factory, tiny_dataset):
    # the uninterrupted run, in a fresh copy
    first, cfg = fresh_copy(tmp_path_factory.mktemp("uninterrupted"), tiny_dataset)
    rc, out = snakemake(first, cfg)
    assert rc == 0, out[-3000:]
    ref = first / "results" / DS
    summary = json.loads((ref / "refine_summary.json").read_text())
    assert summary["accepted"] == 3, summary  # a resume test of failed queries would compare little

    # the second run, in another fresh copy, from nothing: killed in mvs_depth once it has written depth maps
    checkout, cfg = fresh_copy(tmp_path_factory.mktemp("resumed"), tiny_dataset)
    res, logs = checkout / "results" / DS, checkout / "logs" / DS
    depth_log = logs / "mvs_depth.log"
    run_and_kill(checkout, cfg, lambda: depth_log.exists() and "photometric 3/" in depth_log.read_text(), "mvs_depth")
    assert not (res / "mesh" / "depth_report.json").exists()
    assert any((res / "mvs" / "depth" / "photometric").glob("*.npz"))  # it was killed at work, maps half done

    # resumed (the SfM kept, mvs_depth from the start), and killed again in refine_query once one query is done
    queries = sorted(io.read_camera_records(checkout / "data" / DS / "queries_with_intrinsics.txt"))
    jsons = {q: res / "refine" / f"{to_wildcard(q)}.json" for q in queries}
    qlogs = {q: logs / "refine" / f"{to_wildcard(q)}.log" for q in queries}

    killed_log = checkout.parent / "killed_in_refine_query.log"

    def refining():
        """A refine_query job finished (Snakemake says so once it has recorded it: its record is then not
        incomplete; a query's JSON alone is written before its other outputs) and a query without a record
        at work (an iteration done)."""
        if not (killed_log.exists() and re.search(r"Finished jobid: \d+ \(Rule: refine_query\)", killed_log.read_text())):
            return False
        todo = [q for q in queries if not jsons[q].exists()]
        return any(qlogs[q].exists() and "iteration 1:" in qlogs[q].read_text() for q in todo)

    unlock_stale(checkout)
    refused_as_incomplete(checkout, cfg, f"results/{DS}/mvs")
    run_and_kill(checkout, cfg, refining, "refine_query", "--rerun-incomplete")
    ran = Counter(_rules_run(killed_log.read_text()))
    assert ran["mvs_depth"] == 1 and ran["sfm_base"] == ran["sfm_extend"] == 0, ran
    done = {q: jsons[q].stat().st_mtime_ns for q in queries if jsons[q].exists()}
    assert 1 <= len(done) < len(queries), done
    assert not (res / "refined_poses.txt").exists()

    # resumed: the queries left unfinished are refined, the finished ones kept; then the collection
    # (a plain run would refuse only if a killed query had written one of its outputs: not checked here)
    unlock_stale(checkout)
    rc, out = snakemake(checkout, cfg, "--rerun-incomplete")
    assert rc == 0, out[-3000:]
    ran = Counter(_rules_run(out))
    assert ran["refined_poses"] == 1 and ran["mvs_depth"] == ran["mvs_mesh"] == 0, ran
    assert len(queries) - len(done) <= ran["refine_query"] <= len(queries) - 1, ran
    kept = [q for q in done if jsons[q].stat().st_mtime_ns == done[q]]
    assert len(kept) == len(queries) - ran["refine_query"], (kept, ran)

    assert differences(ref, res) == []
