"""Scaling out the refinement (refpose.scale, docs/scaling.md): queries refined in batches give the same
per-query outputs as one job per query; the workflow plans batch jobs."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from refpose import io
from refpose.cameras import make_camera
from refpose.names import to_wildcard
from refpose.poses import Pose, perturb
from refpose.refine import RefineConf, batch_file_names, query_job, run_batch, write_query_outputs
from refpose.scale import ScaleConf, batches, refine_settings

REPO = Path(__file__).resolve().parents[1]


# --- batches -------------------------------------------------------------------------------------------


def test_batches_keep_the_order_and_the_last_one_takes_the_rest():
    names = [f"q{i}" for i in range(5)]
    assert batches(names, 2) == {"b000": ["q0", "q1"], "b001": ["q2", "q3"], "b002": ["q4"]}
    assert batches(names, 1) == {f"b{i:03d}": [n] for i, n in enumerate(names)}
    assert batches(names, 10) == {"b000": names}
    # a query added at the end changes the last batch only
    more = batches(names + ["q5"], 2)
    assert more["b000"] == ["q0", "q1"] and more["b001"] == ["q2", "q3"] and more["b002"] == ["q4", "q5"]
    with pytest.raises(ValueError, match="group_size must be at least 1"):
        batches(names, 0)


def test_scale_keys_are_not_refinement_settings():
    conf = {"features": "xfeat", "num_iterations": 5, "group_size": 4, "tiles": True, "tile_size_m": 10.0}
    assert refine_settings(conf) == {"features": "xfeat", "num_iterations": 5}
    s = ScaleConf.from_conf(conf)
    assert (s.group_size, s.tiles, s.tile_size_m) == (4, True, 10.0)
    assert ScaleConf().tile_settings() is None and s.tile_settings() == {"margin_m": 5.0, "margin_deg": 10.0, "far_m": None}


# --- a batch job's outputs equal the single jobs' -----------------------------------------------------


def _without_times(obj):
    """A record with every time field (``seconds``, ``seconds_*``) removed."""
    if isinstance(obj, dict):
        return {k: _without_times(v) for k, v in obj.items() if not k.startswith("seconds")}
    if isinstance(obj, list):
        return [_without_times(v) for v in obj]
    return obj


@pytest.fixture(scope="module")
def wall_queries(small_mesh, tmp_path_factory):
    """Four queries of the textured wall: two real images (the wall rendered at the true pose, darkened and
    noisy; the initial pose 0.2 m / 1.5 deg off), one whose image is missing, one without an initial pose,
    and one whose initial-pose record is not JSON (the batch's own error path)."""
    from refpose.render import make_renderer

    d = tmp_path_factory.mktemp("queries")
    cam = make_camera("PINHOLE", 320, 240, [260, 260, 160, 120])
    rec_cam = {"model": "PINHOLE", "width": 320, "height": 240, "params": [260.0, 260.0, 160.0, 120.0]}
    r = make_renderer("raycast", small_mesh)
    rng = np.random.default_rng(3)
    out = []
    for i, name in enumerate(["q/a.jpg", "q/b.jpg", "q/missing.jpg", "q/none.jpg", "q/broken.jpg"]):
        truth = Pose.look_at([0.4 * i - 0.5, 0.2, 0.0], [0.2 * i, 0.0, 6.0], up=(0, -1, 0))
        image = d / to_wildcard(name)
        if name != "q/missing.jpg":
            rgb, _ = r.render(cam, truth)
            io.write_image(image, np.clip(rgb * 0.6 + rng.normal(0, 3, rgb.shape), 0, 255).astype(np.uint8))
        pose = None if name == "q/none.jpg" else perturb(truth, 0.2, 1.5, rng).to_record()
        init = d / f"{to_wildcard(name)}.json"
        record = {"query": name, "camera": rec_cam, "pose": pose, "source": "test", "reason": "no pose" if pose is None else ""}
        if name == "q/broken.jpg":
            init.write_text("{not json")
        else:
            io.write_json(init, record)
        out.append({"wildcard": to_wildcard(name), "initial": str(init), "image": str(image)})
    return out


def _read_outputs(folder: Path, wildcard: str):
    rec, inl, fig = (folder / n for n in batch_file_names(wildcard))
    return io.read_json(rec), pd.read_parquet(inl), io.read_image(fig)


def test_batches_of_two_give_the_outputs_of_one_job_per_query(wall_queries, small_mesh, tmp_path):
    conf = RefineConf(renderer="raycast", num_iterations=3)
    single, batched = tmp_path / "single", tmp_path / "batched"
    for q in wall_queries[:-1]:  # one job per query, as rule refine_query (the mesh loaded each time)
        out, table, fig = query_job(io.read_json(q["initial"]), q["image"], small_mesh, conf)
        write_query_outputs(out, table, fig, *(single / n for n in batch_file_names(q["wildcard"])))
    status = {}
    for _, group in batches(list(range(len(wall_queries))), 2).items():
        status |= run_batch([wall_queries[i] for i in group], small_mesh, conf, batched)
    assert status == {
        "q__a.jpg": "accepted",
        "q__b.jpg": "accepted",
        "q__missing.jpg": "failed",
        "q__none.jpg": "skipped",
        "q__broken.jpg": "failed",
    }
    for q in wall_queries[:-1]:
        a, b = _read_outputs(single, q["wildcard"]), _read_outputs(batched, q["wildcard"])
        assert _without_times(a[0]) == _without_times(b[0]), q["wildcard"]
        pd.testing.assert_frame_equal(a[1], b[1])
        assert np.array_equal(a[2], b[2])
    accepted = _read_outputs(batched, "q__a.jpg")
    assert len(accepted[1]) > 10 and accepted[0]["iterations"][0]["seconds"]["total"] > 0
    # a query whose record is broken ends failed with the reason; the queries after it were refined
    broken = _read_outputs(batched, "q__broken.jpg")[0]
    assert broken["status"] == "failed" and "error in the batch job: JSONDecodeError" in broken["reason"]
    assert broken["query"] == "q/broken.jpg" and len(_read_outputs(batched, "q__broken.jpg")[1]) == 0


def test_a_mesh_that_does_not_load_fails_each_query_of_the_batch_as_its_own_job(wall_queries, tmp_path):
    broken = tmp_path / "broken.ply"
    broken.write_text("ply\nthis is not a mesh\n")
    conf = RefineConf(renderer="raycast")
    status = run_batch(wall_queries[:2], broken, conf, tmp_path / "out")
    assert status == {"q__a.jpg": "failed", "q__b.jpg": "failed"}
    q = wall_queries[0]
    single, _, _ = query_job(io.read_json(q["initial"]), q["image"], broken, conf)
    assert _read_outputs(tmp_path / "out", "q__a.jpg")[0]["reason"] == single["reason"]
    assert f"mesh {broken} could not be used" in single["reason"]


# --- the workflow ------------------------------------------------------------------------------------


def test_dry_run_plans_batch_jobs_with_group_size(tmp_path):
    from tests.test_workflow import copy_checkout

    co = copy_checkout(tmp_path / "refpose")
    (co / "scale.yaml").write_text("refine: {group_size: 5}\n")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "snakemake",
            "-n",
            "--cores",
            "2",
            "--configfile",
            "config.yaml",
            "scale.yaml",
            "--quiet",
            "rules",
        ],
        cwd=co,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    counts = {}
    for line in (r.stdout + r.stderr).splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[1].isdigit():
            counts[parts[0]] = int(parts[1])
    assert counts.get("refine_batch") == 5, counts  # 24 queries, 5 a batch
    assert counts.get("refine_query") == 24, counts  # the copies to the per-query files
    assert counts.get("refined_poses") == 1 and counts.get("uncertainty_query") == 24, counts
    json.dumps(counts)

