"""The Snakemake workflow as a user runs it, in a copy of the repository's tracked files."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from refpose import io

REPO = Path(__file__).resolve().parents[1]


def tracked_files():
    try:
        out = subprocess.run(
            ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
            cwd=REPO,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.split()
        return [f for f in out if (REPO / f).is_file()]
    except (subprocess.CalledProcessError, FileNotFoundError):
        skip = {".venv", "data", "results", "logs", "benchmarks", ".snakemake", ".git"}
        return [str(p.relative_to(REPO)) for p in REPO.rglob("*") if p.is_file() and not (set(p.relative_to(REPO).parts) & skip)]


def copy_checkout(dst: Path) -> Path:
    """The repository's files copied to ``dst``: a fresh checkout, nothing generated."""
    for f in tracked_files():
        (dst / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / f, dst / f)
    return dst


@pytest.fixture(scope="module")
def checkout(tmp_path_factory):
    """A fresh checkout: the repository's files, nothing generated."""
    return copy_checkout(tmp_path_factory.mktemp("checkout") / "refpose")


def snakemake(cwd, *args, timeout=2400, shadow=False):
    """``snakemake --cores 2 args`` in ``cwd`` (the timeout only stops a hung run: a tiny run takes about 10
    minutes alone on 2 cores); with ``shadow`` every job runs in a shadow directory that
    holds only its declared inputs (rules/common.smk: REFPOSE_SHADOW), so an undeclared read fails."""
    env = dict(os.environ, PYOPENGL_PLATFORM="egl", REFPOSE_SHADOW="minimal" if shadow else "")
    return subprocess.run(
        [sys.executable, "-m", "snakemake", "--cores", "2", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_dry_run_lists_jobs(checkout):
    r = snakemake(checkout, "-n")
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout + r.stderr
    for rule in (
        "synthesize_scene",
        "check_dataset",
        "scene_difficulty",
        "sfm_base",
        "sfm_extend",
        "sfm_reference",
        "initial_pose",
        "initial_poses",
        "gt_sfm",
        "mvs_depth",
        "mvs_fuse",
        "mvs_mesh",
        "gt_mesh",
        "refine_query",
        "refined_poses",
        "gt_refine",
        "gt_floor",
        "baseline_model",
        "baseline_learned_model",
        "baseline_query",
        "baseline_poses",
        "baseline_differences",
        "baseline_figure",
        "gt_baselines",
        "refine_compare",
        "compare_poses",
        "uncertainty_query",
        "uncertainty_table",
        "gt_uncertainty",
        "dcre_points",
        "twin_dcre_points",
        "table1_twin",
        "package",
        "package_exports",
        "package_provenance",
        "package_manifest",
        "all",
    ):
        assert rule in out
    assert "data/synthtown/queries_with_intrinsics.txt" in out
    # the static DAG: on fresh results the dry run lists every query's jobs (no checkpoint)
    ran = _rules_run(out)
    assert ran.count("initial_pose") == ran.count("refine_query") == ran.count("baseline_figure") == 24, ran
    assert ran.count("baseline_query") == 48  # one job per query and method
    assert ran.count("uncertainty_query") == ran.count("refine_compare") == ran.count("dcre_points") == 24
    assert "sensitivity_cell" not in ran  # its own target
    assert ran.count("twin_dcre_points") == 48  # one job per query and twin reference (initial, truth)
    assert "results/synthtown/evaluation/table1.md" in out
    assert "rule evaluate:" not in out  # no submissions in the shipped config
    assert "results/synthtown/refine/query__night__0024.jpg" in out
    assert "results/synthtown/baselines/learned/query__night__0024.jpg.json" in out


def test_dry_run_with_the_invsfm_view_and_batches(checkout, tmp_path):
    """refine.views [mesh, invsfm] adds rule invsfm_train, whose weights every refinement job reads; with
    refine.group_size 4 the 24 queries are refined by 6 batch jobs, each query's outputs then copied (and
    the same for the comparison refinement of the uncertainty)."""
    extra = tmp_path / "views.yaml"
    extra.write_text("refine:\n  views: [mesh, invsfm]\n  group_size: 4\n")
    r = snakemake(checkout, "-n", "--configfile", "config.yaml", str(extra))
    assert r.returncode == 0, r.stdout + r.stderr
    ran = _rules_run(r.stdout + r.stderr)
    assert ran.count("invsfm_train") == 1 and ran.count("refine_batch") == ran.count("compare_batch") == 6, ran
    assert ran.count("refine_query") == ran.count("refine_compare") == 24, ran
    assert "results/synthtown/invsfm/weights.pt" in r.stdout


def test_the_dag_is_built_without_pycolmap_open3d_or_torch(checkout):
    """Building the DAG (input functions, params) reads lists only: a dry run works where pycolmap, Open3D
    and torch cannot even be imported (e.g. a cluster's head node, and no seconds lost per job)."""
    code = (
        "import sys; sys.modules.update(pycolmap=None, open3d=None, torch=None); from snakemake.cli import main; "
        "sys.argv = ['snakemake', '-n', '--cores', '1']; main()"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=checkout, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "refine_query" in r.stdout, r.stdout[-2000:] + r.stderr[-2000:]


def test_misspelled_config_key_is_named(checkout):
    r = snakemake(checkout, "-n", "--config", "datset=synthtown_tiny")
    assert r.returncode != 0
    assert "unknown key 'datset' in (top level) (did you mean 'dataset'?)" in r.stdout + r.stderr


def test_missing_dataset_folder_is_named(checkout, tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("dataset: mine\ndatasets:\n  mine: {}\n")
    r = snakemake(checkout, "-n", "--configfile", str(cfg))
    assert r.returncode != 0
    assert "dataset 'mine': folder data/mine/ not found" in r.stdout + r.stderr


def test_tiny_preset_end_to_end(checkout):
    # two propagation passes instead of the default one, so that the tiny run covers the passes' plumbing
    cfg = checkout / "config.yaml"
    text = cfg.read_text()
    assert "  propagation_passes: 1 " in text
    cfg.write_text(text.replace("  propagation_passes: 1 ", "  propagation_passes: 2 "))
    r = snakemake(checkout, "--config", "dataset=synthtown_tiny", shadow=True)  # every job reads only what it declares
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    # the default refine.group_size (4): the 3 queries' per-query stages in one batch job each, then copied
    ran = _rules_run(r.stdout + r.stderr)
    batch_rules = ("refine_batch", "compare_batch", "baseline_figure_batch")
    assert all(ran.count(b) == 1 for b in batch_rules) and ran.count("baseline_batch") == 2, ran  # sift, learned
    assert ran.count("dcre_batch") == 3 and ran.count("dcre_points") == 3 and ran.count("twin_dcre_points") == 6, ran
    res = checkout / "results" / "synthtown_tiny"
    check = json.loads((res / "dataset_check.json").read_text())
    assert check["queries"] == 3 and check["db_images"] == 16
    diff = json.loads((res / "scene" / "difficulty.json").read_text())
    assert diff["n_pairs"] == 2 and all(p["keypoints_a"] > 0 for p in diff["pairs"])
    assert (checkout / "data" / "synthtown_tiny" / "preview.jpg").stat().st_size > 10_000
    assert (checkout / "logs" / "synthtown_tiny" / "synthesize_scene.log").read_text().count("[synthesize]") > 3
    assert (checkout / "benchmarks" / "synthtown_tiny" / "synthesize_scene.tsv").exists()
    sfm = json.loads((res / "sfm" / "base_report.json").read_text())
    assert sfm["registered_fraction"] >= 0.9 and sfm["alignment"]["residual_median_m"] < 0.02
    assert (res / "sfm" / "base" / "images.bin").exists()
    assert "Elapsed time" in (checkout / "logs" / "synthtown_tiny" / "sfm_base.log").read_text()  # COLMAP's own log lines
    ext = json.loads((res / "sfm" / "extended_report.json").read_text())
    assert ext["extra_registered_fraction"] >= 0.9 and ext["sequence_registered"] >= 3
    # a base model built here: the extension adjusted its frames with the new images (sfm.extend_base_poses
    # auto), then put them back onto their base centres; they moved by less than the base's own accuracy
    import numpy as np
    import pycolmap

    base = pycolmap.Reconstruction(str(res / "sfm" / "base"))
    extended = pycolmap.Reconstruction(str(res / "sfm" / "extended"))
    assert ext["base_poses"] == "adjusted" and ext["realignment"]["inliers"] == base.num_reg_images()
    for im in base.images.values():
        moved = np.linalg.norm(im.projection_center() - extended.find_image_with_name(im.name).projection_center())
        assert moved < 0.05, im.name
    assert extended.num_reg_images() == base.num_reg_images() + ext["extra_registered"] + ext["sequence_registered"]
    # the published reference model: the database images only, with their extended (adjusted) poses
    ref = pycolmap.Reconstruction(str(res / "sfm" / "reference"))
    assert {im.name for im in ref.images.values()} == {im.name for im in base.images.values() if im.has_pose}
    for im in ref.images.values():
        assert np.array_equal(
            np.asarray(im.cam_from_world().params), np.asarray(extended.find_image_with_name(im.name).cam_from_world().params)
        ), im.name
    stats = json.loads((res / "sfm" / "stats.json").read_text())["reference"]
    assert stats["db_poses"] == "adjusted" and stats["db_centre_shift_from_base_max_m"] < 0.05
    # no model the workflow writes holds a night query
    queries = io.read_cameras(checkout / "data" / "synthtown_tiny" / "queries_with_intrinsics.txt")
    for model in (base, extended, ref):
        assert not {im.name for im in model.images.values()} & set(queries)
    stats = json.loads((res / "sfm" / "stats.json").read_text())
    assert set(stats) == {"base", "extended", "reference"}
    for m in stats.values():
        assert {"images", "points", "observations", "mean_track_length", "mean_reprojection_error_px"} <= set(m)
    assert stats["reference"]["images"] == ref.num_reg_images() and stats["reference"]["points"] == ref.num_points3D()
    # initial poses: every night query of the tiny preset has one (two from day photos, one given)
    init = io.read_poses(res / "initial_poses.txt")
    assert sorted(init) == sorted(io.read_cameras(checkout / "data" / "synthtown_tiny" / "queries_with_intrinsics.txt"))
    gt = json.loads((res / "gt" / "sfm.json").read_text())
    for key in (
        "db_registered_fraction",
        "db_position_error_median_m",
        "db_position_error_p90_m",
        "db_rotation_error_median_deg",
        "extra_registered_fraction",
        "extra_position_error_median_m",
        "initial_position_error_median_m",
        "initial_rotation_error_median_deg",
    ):
        assert isinstance(gt[key], float), key
    assert gt["db_registered_fraction"] >= 0.9 and gt["db_position_error_median_m"] < 0.02
    # the initial poses of the paired queries are those of their day photos, < 0.5 m / 4 deg from the truth
    assert gt["initial_position_error_median_m"] < 1.0
    # the dense mesh, and its accuracy against the true surface
    mesh_stats = json.loads((res / "mesh" / "stats.json").read_text())
    assert mesh_stats["faces"] > 10_000 and (res / "mesh" / "fused.ply").stat().st_size > 100_000
    depth_report = json.loads((res / "mesh" / "depth_report.json").read_text())
    assert depth_report["backend"] in ("cpu", "colmap") and len(depth_report["seconds_per_view"]) >= 15
    depth_log = (checkout / "logs" / "synthtown_tiny" / "mvs_depth.log").read_text()
    assert "[mvs] photometric 1/" in depth_log and "[mvs] propagated (pass 2/2) 1/" in depth_log  # progress per view and pass
    # two propagation passes: the first pass's maps are kept, both passes are reported
    assert len(list((res / "mvs" / "depth" / "propagated_1").glob("*.npz"))) == len(depth_report["seconds_per_view"])
    assert set(depth_report["propagation"]) == set(depth_report["propagation_pass_2"]) == set(depth_report["seconds_per_view"])
    gt_mesh = json.loads((res / "gt" / "mesh.json").read_text())
    assert gt_mesh["accuracy_median_m"] < 0.06 and gt_mesh["completeness_10cm"] > 0.4
    assert set(gt_mesh["completeness_10cm_by_class"]) <= {"ground", "facade", "facade_weak", "other"}
    assert abs(sum(gt_mesh["seen_share_by_class"].values()) - 1) < 1e-6
    # where the tail lies: each class's share of the mesh, and of its samples beyond 10 cm, sum to 1
    by_class = gt_mesh["accuracy_by_class"].values()
    assert abs(sum(c["mesh_share"] for c in by_class) - 1) < 1e-6
    assert gt_mesh["accuracy_beyond_10cm"] == 0 or abs(sum(c["share_of_beyond_10cm"] for c in by_class) - 1) < 1e-6
    assert (res / "figures" / "mesh_errors.png").stat().st_size > 10_000
    # the refinement: each query's record, inliers and figure; all queries in refined_poses.txt
    queries = io.read_cameras(checkout / "data" / "synthtown_tiny" / "queries_with_intrinsics.txt")
    refined = io.read_poses(res / "refined_poses.txt")
    assert sorted(refined) == sorted(queries)
    import pandas as pd

    for q in queries:
        w = q.replace("/", "__")
        rec = json.loads((res / "refine" / f"{w}.json").read_text())
        assert rec["status"] in ("accepted", "failed") and rec["reason"]
        its = rec["iterations"]
        assert 1 <= len(its) <= 5
        for key in ("pose", "matches", "inliers", "effective_inliers", "mean_reprojection_error_px", "seconds"):
            assert key in its[0], key
        assert {"render", "extract", "match", "solve"} <= set(its[0]["seconds"])
        table = pd.read_parquet(res / "refine" / f"{w}_inliers.parquet")
        assert list(table.columns) == ["u", "v", "X", "Y", "Z"]
        if rec["status"] == "accepted":
            sel = its[rec["selected_iteration"] - 1]
            assert len(table) == sel["inliers"] and sel["effective_inliers"] > 10
        assert (res / "figures" / f"{w}.jpg").stat().st_size > 20_000
        log = (checkout / "logs" / "synthtown_tiny" / "refine" / f"{w}.log").read_text()
        if "rule refine_batch" in log:  # refine.group_size > 1 (the default): the iterations are in the batch's log
            batch = Path(log.split(" refined in ")[1].split()[0])  # results/<ds>/refine_batches/<batch>
            log = Path(checkout, "logs", *batch.parts[1:-1], f"{batch.name}.log").read_text()
            assert rec["query"] in log, log[-2000:]
        assert "iteration 1:" in log, log[-2000:]
    gt_ref = json.loads((res / "gt" / "refine.json").read_text())
    for key in (
        "n_queries",
        "accepted_fraction",
        "initial_position_error_median_m",
        "initial_rotation_error_median_deg",
        "position_error_median_m",
        "position_error_p90_m",
        "rotation_error_median_deg",
        "within_0.25m_1deg",
        "within_0.25m_2deg",
        "within_0.5m_5deg",
        "within_5m_10deg",
        "improved_fraction",
    ):
        assert key in gt_ref, key
    assert gt_ref["n_queries"] == 3 and gt_ref["accepted_fraction"] >= 2 / 3
    assert gt_ref["position_error_median_m"] < gt_ref["initial_position_error_median_m"]
    # the loop's noise floor: every query refined once more from its true pose, beside the refinement
    floor = json.loads((res / "gt" / "floor.json").read_text())
    assert floor["n_queries"] == 3 and floor["n_accepted"] >= 2, floor["per_query"]
    assert floor["position_error_median_m"] < 0.1 and floor["rotation_error_median_deg"] < 0.5
    assert set(floor["per_query"]) == set(gt_ref["per_query"])
    assert "[3/3]" in (checkout / "logs" / "synthtown_tiny" / "gt_floor.log").read_text()  # progress per query
    assert (res / "figures" / "floor.png").stat().st_size > 10_000
    # the registration baselines: a record per query and method, the poses files, the comparison
    base = res / "baselines"
    learned = json.loads((base / "learned" / "report.json").read_text())
    assert learned["features"] == "xfeat" and learned["stats"]["points"] > 500  # baselines.learned_features null: refine.features
    assert pycolmap.Reconstruction(str(base / "learned" / "model")).num_reg_images() == learned["images"]
    for method in ("sift", "learned"):
        poses = io.read_poses(base / f"{method}_poses.txt")
        summ = json.loads((base / f"{method}_summary.json").read_text())
        assert summ["n_queries"] == 3 and summ["registered"] == len(poses) >= 1, summ
        for q in queries:
            rec = json.loads((base / method / f"{q.replace('/', '__')}.json").read_text())
            assert rec["status"] in ("registered", "failed") and rec["reason"] and rec["candidates"]
            for key in ("num_matches", "num_correspondences", "num_inliers", "num_effective_inliers"):
                assert isinstance(rec[key], int), key
            assert (rec["status"] == "registered") == (q in poses)
    diff = pd.read_parquet(base / "differences.parquet")
    assert sorted(diff["query"]) == sorted(queries)
    assert {"refined_status", "sift_position_m", "sift_rotation_deg", "learned_position_m", "initial_position_m"} <= set(
        diff.columns
    )
    assert (res / "figures" / "baselines_cumulative.png").stat().st_size > 20_000
    for q in queries:
        assert (res / "figures" / "baselines" / f"{q.replace('/', '__')}.jpg").stat().st_size > 20_000
    # the uncertainty of every accepted pose, and its calibration against the truth
    unc = pd.read_parquet(res / "uncertainty.parquet")
    assert set(unc["query"]) == set(queries)
    for q in queries:
        rec = json.loads((res / "uncertainty" / f"{q.replace('/', '__')}.json").read_text())
        refined_ok = json.loads((res / "refine" / f"{q.replace('/', '__')}.json").read_text())["status"] == "accepted"
        assert rec["status"] == ("ok" if refined_ok else "not_refined"), rec
        if refined_ok:
            got = {(e["estimator"], e.get("fraction")) for e in rec["estimates"]}
            assert got >= {
                ("first_order", None),
                ("monte_carlo", None),
                ("prev_iter", None),
                ("compare_features", None),
                ("sampling", 0.1),
                ("sampling", 0.9),
            }
            comp = next(e for e in rec["estimates"] if e["estimator"] == "compare_features")
            assert comp["features"] == "aliked+lightglue" and comp["status"] in ("ok", "compare_not_accepted"), comp
    compare = json.loads((res / "compare" / "refine_summary.json").read_text())
    assert set(compare["queries"]) == set(queries) and compare["accepted"] >= 2, compare
    assert all(
        json.loads((res / "compare" / "refine" / f"{q.replace('/', '__')}.json").read_text())["features"] == "aliked+lightglue"
        for q in queries
    )
    unc_summary = json.loads((res / "uncertainty_summary.json").read_text())
    assert unc_summary["reported"]["estimate"] == "sampling_0.1/median" and set(unc_summary["reported_uncertainty"]) == set(
        queries
    )
    gt_unc = json.loads((res / "gt" / "uncertainty.json").read_text())
    assert "sampling_0.1/median" in gt_unc["estimates"] and "bounds_both_2x" in gt_unc["estimates"]["first_order/p90"]
    assert (res / "figures" / "uncertainty_calibration.png").stat().st_size > 20_000
    gt_base = json.loads((res / "gt" / "baselines.json").read_text())
    assert set(gt_base["methods"]) == {"sift", "learned", "refined"}
    for m in gt_base["methods"].values():
        for key in (
            "registered_fraction",
            "position_error_median_m",
            "rotation_error_p90_deg",
            "within_0.25m_2deg",
            "within_5m_10deg",
        ):
            assert key in m, key
    # the packaged dataset: every table reads with its schema; the manifest's rows and hashes, and the
    # provenance's hashes, are the files'; one provenance row per refinement; refpose provenance runs
    from refpose.package import schema as pkg

    ds = res / "dataset"
    manifest = json.loads((ds / "manifest.json").read_text())
    for name, t in manifest["tables"].items():
        assert pkg.read_table(ds, name).num_rows == t["rows"], name
        assert pkg.sha256_file(ds / t["path"]) == t["sha256"], name
    packaged = pkg.read_table(ds, "queries").to_pylist()
    assert [r["name"] for r in packaged] == list(queries)
    assert manifest["queries"]["released"] == pkg.read_table(ds, "reference_poses").num_rows >= 1
    prov = pkg.read_table(ds, "provenance").to_pylist()
    assert sum(r["rule"] == "refine_query" and r["output"].endswith(".json") for r in prov) == len(queries)
    for r in prov:
        for f in [{"path": r["output"], "sha256": r["sha256"]}, *r["inputs"]]:
            if (checkout / f["path"]).is_file():
                assert pkg.sha256_file(checkout / f["path"]) == f["sha256"], (r["output"], f["path"])
    pr = subprocess.run(
        [sys.executable, "-m", "refpose.cli", "provenance", str(ds), next(iter(queries))],
        cwd=checkout,
        capture_output=True,
        text=True,
    )
    assert pr.returncode == 0 and "<- refine_query" in pr.stdout, pr.stdout[-2000:] + pr.stderr[-2000:]
    # only the ground-truth evaluation rules (and the generator that writes it) touch ground_truth/
    summary = snakemake(checkout, "--detailed-summary", "--config", "dataset=synthtown_tiny")
    assert summary.returncode == 0, summary.stderr[-2000:]
    rows = [line.split("\t") for line in summary.stdout.splitlines() if "\t" in line]
    header = rows[0]
    readers = {row[header.index("rule")] for row in rows[1:] if "ground_truth/" in row[header.index("input-file(s)")]}
    assert readers and readers <= {
        "gt_sfm",
        "gt_mesh",
        "gt_refine",
        "gt_floor",
        "gt_baselines",
        "gt_uncertainty",
        "twin_dcre_points",
        "dcre_batch",  # in batches, the twin's DCRE points at the true poses (ref=truth)
        "table1_twin",
    }, readers
    # the figures are in the Snakemake report
    rep = snakemake(checkout, "--report", "report.zip", "--config", "dataset=synthtown_tiny")
    assert rep.returncode == 0, rep.stderr[-2000:]
    import zipfile

    names = zipfile.ZipFile(checkout / "report.zip").namelist()
    for q in queries:
        # the refinement's figure and the baselines' review sheet (the report keeps the file names only)
        assert sum(n.endswith(q.replace("/", "__") + ".jpg") for n in names) == 2, q
    assert any(n.endswith("baselines_cumulative.png") for n in names)
    assert any(n.endswith("uncertainty_calibration.png") for n in names)
    assert any(n.endswith("mesh_errors.png") for n in names)
    assert any(n.endswith("floor.png") for n in names)
    # a second run has nothing to do
    r2 = snakemake(checkout, "-n", "--config", "dataset=synthtown_tiny")
    assert r2.returncode == 0 and "Nothing to be done" in r2.stdout + r2.stderr
    # the sensitivity target (not in the default one), on a 2 x 2 grid, one start per cell, one query, a
    # job per cell (as profiles/slurm sets)
    sens = checkout / "sensitivity.yaml"
    sens.write_text(
        "dataset: synthtown_tiny\nsensitivity: {trials: 1, queries: 1, rotations_deg: [0, 10], positions_m: [0, 2], cells_per_job: 1}\n"
    )
    r3 = snakemake(checkout, "sensitivity", "--configfile", str(sens), shadow=True)
    assert r3.returncode == 0, r3.stdout[-3000:] + r3.stderr[-3000:]
    assert sorted(_rules_run(r3.stdout + r3.stderr)) == sorted(["sensitivity", "sensitivity_table", *["sensitivity_cell"] * 4])
    s = json.loads((res / "sensitivity_summary.json").read_text())
    assert len(s["queries"]) == 1 and s["success_last"][0][0] == 1.0, s  # from the true pose it stays there
    cells = pd.read_parquet(res / "sensitivity.parquet")
    assert len(cells) == 4 and set(cells["cell"]) == {"r0_p0", "r0_p2", "r10_p0", "r10_p2"}
    assert (res / "figures" / "sensitivity.png").stat().st_size > 20_000
    # the same cells in one job (sensitivity.cells_per_job, as the default 25 runs them): the same records
    # but for the times
    first = {p.name: json.loads(p.read_text()) for p in (res / "sensitivity").rglob("*.json")}
    shutil.rmtree(res / "sensitivity")
    sens.write_text(sens.read_text().replace("cells_per_job: 1", "cells_per_job: 25"))
    r3b = snakemake(checkout, "sensitivity", "--configfile", str(sens), shadow=True)
    assert r3b.returncode == 0, r3b.stdout[-3000:] + r3b.stderr[-3000:]
    ran = sorted(_rules_run(r3b.stdout + r3b.stderr))
    assert ran == sorted(["sensitivity", "sensitivity_table", "sensitivity_batch", *["sensitivity_cell"] * 4]), ran

    def timeless(rec):
        return {
            k: [{a: b for a, b in t.items() if a != "seconds"} for t in v] if k == "trials" else v
            for k, v in rec.items()
            if k != "seconds"
        }

    again = {p.name: json.loads(p.read_text()) for p in (res / "sensitivity").rglob("*.json")}
    assert {k: timeless(v) for k, v in again.items()} == {k: timeless(v) for k, v in first.items()}
    # the evaluation end to end: the Table-1 twin of the default target, a user's submission (the SIFT
    # baseline's poses as a file) scored by rule evaluate, and the same by the command
    t1 = json.loads((res / "evaluation" / "table1.json").read_text())
    assert "refined_gap" in t1["gap"] and (res / "evaluation" / "table1.md").read_text().count("\n|") >= 5, t1
    sub = checkout / "sift_submission.txt"
    shutil.copy(res / "baselines" / "sift_poses.txt", sub)
    ev = checkout / "evaluate.yaml"
    ev.write_text(f"dataset: synthtown_tiny\nevaluate: {{submissions: {{sift: {sub.name}}}}}\n")
    r4 = snakemake(checkout, "--configfile", str(ev), shadow=True)
    assert r4.returncode == 0, r4.stdout[-3000:] + r4.stderr[-3000:]
    # (the provenance reads every output, so it and the manifest are made again with the new ones)
    assert set(_rules_run(r4.stdout + r4.stderr)) <= {"evaluate", "package_provenance", "package_manifest", "all"}
    assert "evaluate" in _rules_run(r4.stdout + r4.stderr)
    summary = json.loads((res / "evaluation" / "submissions" / "summary.json").read_text())
    sift = summary["results"]["sift"]["refined"]
    assert sift["n_queries"] == 3 and sift["n_submitted"] + sift["n_missing"] == 3, sift
    cli = subprocess.run(
        [sys.executable, "-m", "refpose.cli", "evaluate", f"sift={sub}", "-r", f"refined={res}"],
        capture_output=True,
        text=True,
        cwd=checkout,
    )
    assert cli.returncode == 0 and "sift" in cli.stdout, cli.stderr[-2000:]


def _rules_run(output: str) -> list[str]:
    import re

    return re.findall(r"^(?:local)?(?:rule|checkpoint) (\w+):", output, flags=re.M)


def test_pipeline_never_needs_ground_truth(checkout, tiny_dataset, tmp_path):
    """The tiny dataset as a user's own dataset, without ground_truth/: the whole workflow runs (the
    pipeline never reads the truth; every job only what it declares) and no evaluation is asked for. Then
    a night query and the day photo taken beside it are added (the photo in day_night_pairs.txt, not in
    extra_day_images.txt): the dry run lists only that query's jobs, the photo's localization against the
    fixed model and the cheap checks and collections; not the SfM, not the mesh, not the other queries."""
    root = checkout / "data" / "tinycopy"
    shutil.copytree(tiny_dataset, root, ignore=shutil.ignore_patterns("ground_truth", "scene.json", "preview.jpg"))
    query, day = "query/night/0002.jpg", "extra/day/0002.jpg"
    lists = {
        f: (root / f).read_text()
        for f in ("queries_with_intrinsics.txt", "day_night_pairs.txt", "extra_day_images.txt", "db_intrinsics.txt")
    }
    for f, text in lists.items():
        (root / f).write_text("".join(line for line in text.splitlines(True) if not line.startswith((query, day))))
    hidden = tmp_path / "hidden"
    for n in (query, day):
        (hidden / n).parent.mkdir(parents=True, exist_ok=True)
        shutil.move(root / "images" / n, hidden / n)
    cfg = tmp_path / "c.yaml"
    # a cheap mesh, refinement and uncertainty: this test is about the DAG, not about accuracy (the tiny
    # preset's own test runs the default settings)
    cheap = {
        "mvs": {"max_image_size": 256, "coarse_planes": 48, "poisson_depth": 9},
        # one job per query: the DAG asserted below is each query's own (with batches, the default, a query
        # appended to the list re-runs the last batch's jobs: docs/scaling.md)
        "refine": {"num_iterations": 2, "group_size": 1},
        "uncertainty": {"draws": 10, "first_order_samples": 200, "monte_carlo_runs": 10},
    }
    cfg.write_text(yaml.safe_dump({"dataset": "tinycopy", "datasets": {"tinycopy": {}}, **cheap}))
    r = snakemake(checkout, "--configfile", str(cfg), shadow=True)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    res = checkout / "results" / "tinycopy"
    assert (res / "sfm" / "reference" / "images.bin").exists() and (res / "initial_poses.txt").exists()
    assert (res / "mesh" / "mesh.ply").exists()
    assert not (res / "gt").exists()
    assert sorted(io.read_poses(res / "refined_poses.txt")) == ["query/night/0001.jpg", "query/night/0003.jpg"]
    # add the query, its pair and its day photo (with the photo's intrinsics), but not to extra_day_images.txt
    for f in ("queries_with_intrinsics.txt", "day_night_pairs.txt", "db_intrinsics.txt"):
        (root / f).write_text(lists[f])
    for n in (query, day):
        shutil.move(hidden / n, root / "images" / n)
    dry = snakemake(checkout, "-n", "--configfile", str(cfg))
    assert dry.returncode == 0, dry.stdout[-3000:] + dry.stderr[-3000:]
    planned = _rules_run(dry.stdout + dry.stderr)
    per_query = PER_QUERY_RULES
    assert sorted(r for r in planned if r in per_query) == [
        "baseline_figure",
        "baseline_query",
        "baseline_query",
        "dcre_points",
        "initial_pose",
        "localize_day_photo",
        "refine_compare",
        "refine_query",
        "uncertainty_query",
    ], planned
    assert set(planned) <= {*per_query, *COLLECTIONS}, planned
    assert "results/tinycopy/localize/extra__day__0002.jpg.json" in dry.stdout + dry.stderr
    r = snakemake(checkout, "--configfile", str(cfg), shadow=True)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert sorted(_rules_run(r.stdout + r.stderr)) == sorted(planned)
    assert sorted(io.read_poses(res / "refined_poses.txt")) == sorted(io.read_cameras(root / "queries_with_intrinsics.txt"))
    # the photo localized on its own is where it was taken, and gave the query its initial pose
    loc = json.loads((res / "localize" / "extra__day__0002.jpg.json").read_text())
    truth = io.read_poses(tiny_dataset / "ground_truth" / "poses.txt")
    from refpose.poses import Pose, pose_difference

    assert loc["status"] == "localized", loc["reason"]
    dpos, drot = pose_difference(Pose.from_record(loc["pose"]), truth[day])
    assert dpos < 0.1 and drot < 1.0, (dpos, drot)
    report = json.loads((res / "initial_report.json").read_text())
    assert report["source"][query] == f"day_photo:{day}" and report["from_localized_day_photo"] == 1
    # and the model was not touched: the extension did not run again
    ext = json.loads((res / "sfm" / "extended_report.json").read_text())
    assert ext["extra_day_images"] == 1
    # an edited image re-runs exactly the jobs that read it; a file no list names re-runs none
    (root / "images" / "notes.txt").write_text("not an image of the dataset\n")
    dry = snakemake(checkout, "-n", "--configfile", str(cfg))
    assert dry.returncode == 0 and "Nothing to be done" in dry.stdout + dry.stderr, dry.stdout[-2000:]
    # a deleted output is rebuilt, with every job that reads it, directly or not (issue 21, item 4): each is
    # moved out of results/, the dry run lists those jobs, then it is moved back (same content and time)
    from collections import Counter

    moved = tmp_path / "moved"
    moved.mkdir()
    for deleted, expected in DELETED_OUTPUTS.items():
        shutil.move(res / deleted, moved / "out")
        dry = snakemake(checkout, "-n", "--configfile", str(cfg))
        assert dry.returncode == 0, dry.stdout[-3000:] + dry.stderr[-3000:]
        assert Counter(_rules_run(dry.stdout + dry.stderr)) == Counter(expected), (deleted, dry.stdout[-3000:])
        shutil.move(moved / "out", res / deleted)
    dry = snakemake(checkout, "-n", "--configfile", str(cfg))
    assert dry.returncode == 0 and "Nothing to be done" in dry.stdout + dry.stderr, dry.stdout[-2000:]
    io.write_image(root / "images" / query, io.read_image(root / "images" / query)[:, ::-1].copy())  # mirrored: new content
    # (Snakemake re-runs on content: a file merely touched keeps its recorded checksum and re-runs nothing)
    dry = snakemake(checkout, "-n", "--configfile", str(cfg))
    planned = _rules_run(dry.stdout + dry.stderr)
    assert planned.count("refine_query") == planned.count("baseline_figure") == 1, dry.stdout[-3000:]
    assert planned.count("baseline_query") == 2 and "query__night__0002.jpg" in dry.stdout, dry.stdout[-3000:]
    assert planned.count("uncertainty_query") == planned.count("refine_compare") == planned.count("dcre_points") == 1
    # an edited query image: that query's jobs after its initial pose, and the collections
    assert set(planned) <= {*PER_QUERY_RULES, *COLLECTIONS} - {"localize_day_photo", "initial_pose", "initial_poses"}, planned


# the jobs that read the mesh (one per query each; the texture once, mvs.texture), and the collections of
# the per-query results
_MESH_READERS = {
    "mesh_texture": 1,
    "refine_query": 3,
    "refine_compare": 3,
    "baseline_figure": 3,
    "uncertainty_query": 3,
    "dcre_points": 3,
    "compare_poses": 1,
}
_PACKAGE = {"package": 1, "package_exports": 1, "package_provenance": 1, "package_manifest": 1}
_COLLECT = {"refined_poses": 1, "baseline_differences": 1, "uncertainty_table": 1, **_PACKAGE, "all": 1}
# an output of the complete tinycopy run (3 queries; extra/day/0002.jpg localized on its own) -> the jobs a
# dry run plans once it is deleted: the one that writes it and those that read it, directly or not
DELETED_OUTPUTS = {
    "refine/query__night__0001.jpg.json": {
        "refine_query": 1,
        "baseline_figure": 1,
        "uncertainty_query": 1,
        "dcre_points": 1,
        **_COLLECT,
    },
    "mesh/mesh.ply": {"mvs_mesh": 1, **_MESH_READERS, **_COLLECT},
    "mesh/textured.ply": {**_MESH_READERS, **_COLLECT},
    "mesh/fused.ply": {"mvs_fuse": 1, "mvs_mesh": 1, **_MESH_READERS, **_COLLECT},
    "sfm/base": {
        "sfm_base": 1,
        "sfm_extend": 1,
        "sfm_reference": 1,
        "localize_day_photo": 1,
        "initial_pose": 3,
        "initial_poses": 1,
        "mvs_depth": 1,
        "mvs_fuse": 1,
        "mvs_mesh": 1,
        "baseline_model": 1,
        "baseline_learned_model": 1,
        "baseline_query": 6,
        "baseline_poses": 2,
        **_MESH_READERS,
        **_COLLECT,
    },
}

# the jobs of one night query (and of its day photo, localized on its own)
PER_QUERY_RULES = (
    "localize_day_photo",
    "initial_pose",
    "refine_query",
    "refine_compare",
    "baseline_query",
    "baseline_figure",
    "uncertainty_query",
    "dcre_points",
)
# the cheap checks and the collections of the per-query results, which re-run when a query is added
COLLECTIONS = {
    "check_dataset",
    "scene_difficulty",
    "initial_poses",
    "refined_poses",
    "compare_poses",
    "baseline_poses",
    "baseline_differences",
    "uncertainty_table",
    "package",
    "package_exports",
    "package_provenance",
    "package_manifest",
    "all",
}


def test_bad_real_dataset_fails_with_its_reason(checkout, tmp_path):
    """A user's own dataset with a broken list: the job fails and the error names file and line."""
    root = checkout / "data" / "broken"
    (root / "images" / "query").mkdir(parents=True)
    (root / "db_images.txt").write_text("db/missing.jpg\n")
    (root / "queries_with_intrinsics.txt").write_text("query/q.jpg SIMPLE_RADIAL 640 480 500 320 240\n")
    cfg = tmp_path / "c.yaml"
    cfg.write_text("dataset: broken\ndatasets:\n  broken: {}\n")
    r = snakemake(checkout, "results/broken/dataset_check.json", "--configfile", str(cfg))
    assert r.returncode != 0
    log = (checkout / "logs" / "broken" / "check_dataset.log").read_text()
    assert "queries_with_intrinsics.txt:1: image 'query/q.jpg': camera model SIMPLE_RADIAL takes 4 parameters" in log
    assert not (checkout / "results" / "broken" / "dataset_check.json").exists()
