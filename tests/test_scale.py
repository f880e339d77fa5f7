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
    assert ScaleConf().tile_settings() is None
    assert ScaleConf().lod_levels() == 0 and ScaleConf(tile_lod_px=2.0).lod_levels() == 4  # cut only when used
    assert s.tile_settings() == {"margin_m": 5.0, "margin_deg": 10.0, "far_m": None, "lod_px": None, "occlusion": True}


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


def test_a_dcre_batch_writes_the_tables_of_one_job_per_query(small_mesh, tmp_path):
    """rule dcre_batch (one renderer for the batch) and dcre_points (one per query) write the same tables;
    the points lie on the wall (z = 6) on the ray of their pixel, and a query without a pose gets none."""
    from refpose.evaluate.dcre import write_points

    cam = make_camera("PINHOLE", 320, 240, [260, 260, 160, 120])
    poses = [Pose.look_at([0.3 * i - 0.3, 0.1, 0.0], [0.2 * i, 0.0, 6.0], up=(0, -1, 0)) for i in range(2)] + [None]
    jobs = [(f"q/{i}.jpg", cam, p, "test", tmp_path / "batch" / f"{i}.parquet") for i, p in enumerate(poses)]
    write_points(jobs, small_mesh, "raycast", 8)
    for q, c, p, src, out in jobs:
        write_points([(q, c, p, src, tmp_path / "single" / out.name)], small_mesh, "raycast", 8)
        a, b = pd.read_parquet(out), pd.read_parquet(tmp_path / "single" / out.name)
        pd.testing.assert_frame_equal(a, b)
        if p is None:
            assert len(a) == 0
            continue
        assert len(a) > 0.9 * 40 * 30  # the wall fills the view: nearly every 8th pixel of 320 x 240
        X = a[["X", "Y", "Z"]].to_numpy()
        assert np.allclose(X[:, 2], 6.0, atol=1e-3)
        uv = a[["u", "v"]].to_numpy()
        assert set(np.unique(uv[:, 0] - 0.5)) <= set(range(4, 320, 8))  # the middle of each 8 x 8 block
        # each point projects to its pixel (COLMAP's pinhole: u = f x / z + c, pixel centres at +0.5)
        Xc = X @ p.R.T + p.t
        assert np.allclose(260 * Xc[:, :2] / Xc[:, 2:] + [160, 120], uv, atol=1e-3)


def test_review_sheets_with_a_batch_refiner_are_those_of_one_job_per_query(wall_queries, small_mesh):
    """rule baseline_figure_batch draws each query's review sheet with one refiner (one mesh load); rule
    baseline_figure (one job per query) makes its own: the sheets are the same images (the refined and
    SIFT rows at the initial pose, the learned row without a pose: a row saying why)."""
    from refpose.baselines.review import review_sheet
    from refpose.refine import make_refiner

    refine = {"renderer": "raycast"}
    shared = make_refiner(small_mesh, RefineConf.from_conf(refine))
    for q in wall_queries[:2]:
        init = io.read_json(q["initial"])
        refined = {"status": "accepted", "pose": init["pose"]}
        baselines = {"sift": {"pose": init["pose"]}, "learned": {"pose": None, "reason": "not registered"}}
        own = review_sheet(q["image"], init, refined, baselines, small_mesh, refine)
        batch = review_sheet(q["image"], init, refined, baselines, small_mesh, refiner=shared)
        assert own.shape == batch.shape and own.dtype == np.uint8
        assert np.array_equal(own, batch)
        assert own.shape[0] > 240 and own.std() > 10  # a sheet with the rows drawn, not a blank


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
    (co / "scale.yaml").write_text("refine: {group_size: 5, tiles: true}\n")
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
    assert counts.get("compare_batch") == 5 and counts.get("refine_compare") == 24, counts  # the comparison alike
    assert counts.get("mesh_tiles") == 1, counts
    # the DCRE points alike, at the refined poses and at the twin's two other references
    assert counts.get("dcre_batch") == 15 and counts.get("dcre_points") == 24 and counts.get("twin_dcre_points") == 48, counts
    assert counts.get("baseline_figure_batch") == 5 and counts.get("baseline_figure") == 24, counts  # the review sheets
    assert counts.get("baseline_batch") == 10 and counts.get("baseline_query") == 48, counts  # each method's batches
    assert counts.get("refined_poses") == 1 and counts.get("uncertainty_query") == 24, counts
    json.dumps(counts)


# --- mesh tiles ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def block_mesh(tmp_path_factory):
    """A 60 m x 60 m ground grid (1 m cells) with 12 boxes on it, random vertex colours: a scene that
    spans many 10 m tiles, with faces that straddle tile borders (the boxes)."""
    import open3d as o3d
    import trimesh

    rng = np.random.default_rng(0)
    n = 61
    u, v = np.meshgrid(np.linspace(-30, 30, n), np.linspace(-30, 30, n))
    V = [np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], 1)]
    idx = np.arange(n * n).reshape(n, n)
    F = [
        np.concatenate(
            [
                np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1]], -1).reshape(-1, 3),
                np.stack([idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]], -1).reshape(-1, 3),
            ]
        )
    ]
    off = len(V[0])
    for _ in range(12):
        b = trimesh.creation.box(extents=rng.uniform([3, 3, 4], [9, 9, 12]))
        b = b.subdivide().subdivide()
        b.apply_translation([*rng.uniform(-25, 25, 2), b.extents[2] / 2])
        V.append(np.asarray(b.vertices))
        F.append(np.asarray(b.faces) + off)
        off += len(b.vertices)
    V, F = np.concatenate(V), np.concatenate(F)
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(F))
    m.vertex_colors = o3d.utility.Vector3dVector(rng.integers(0, 256, (len(V), 3)) / 255.0)
    path = tmp_path_factory.mktemp("blocks") / "mesh.ply"
    o3d.io.write_triangle_mesh(str(path), m)
    return path


def test_tiles_hold_every_face_once_unchanged(block_mesh, tmp_path):
    from refpose.render import load_mesh
    from refpose.render.tiles import cut_tiles, read_index

    V, F, C = load_mesh(block_mesh)
    index = cut_tiles(block_mesh, tmp_path / "tiles", 10.0)
    assert index["axes"] == [0, 1] and index["faces"] == len(F)
    assert sum(t["faces"] for t in index["tiles"]) == len(F) and len(index["tiles"]) >= 36

    def faces_as_points(V, F, C):  # each face as its vertices' coordinates and colours, order-free
        rows = np.concatenate([V[F].reshape(len(F), 9), np.round(C[F] * 255).reshape(len(F), 9)], 1)
        return rows[np.lexsort(rows.T[::-1])]

    parts = [load_mesh(tmp_path / "tiles" / t["file"]) for t in index["tiles"]]
    together = [np.concatenate(a) for a in zip(*[(faces_as_points(*p),) for p in parts])][0]
    assert np.array_equal(faces_as_points(V, F, C), together[np.lexsort(together.T[::-1])])
    for t, (Vt, Ft, _) in zip(index["tiles"], parts):
        assert t["faces"] == len(Ft) and t["vertices"] == len(Vt)
        lo, hi = np.asarray(t["bounds"])
        assert np.array_equal(lo, Vt.min(0)) and np.array_equal(hi, Vt.max(0))
        # every face's centroid lies in the tile's cell (10 m from the index's origin)
        cell = np.floor((Vt[Ft].mean(1)[:, :2] - index["origin"]) / 10.0)
        assert (cell == t["cell"]).all()
    folder, again = read_index(tmp_path / "tiles")
    assert again == index and folder == tmp_path / "tiles"
    # a coarser level whose file leaves the folder, or levels out of order, are refused naming the index
    from refpose.errors import InputError

    for lods in ([{"file": "../x.ply", "voxel_m": 0.2}], [{"file": "a.ply", "voxel_m": 0.4}, {"file": "b.ply", "voxel_m": 0.2}]):
        bad = json.loads(json.dumps(index))
        bad["tiles"][0]["lods"] = lods
        (tmp_path / "bad").mkdir(exist_ok=True)
        (tmp_path / "bad" / "index.json").write_text(json.dumps(bad))
        with pytest.raises(InputError, match="index.json: tile 0 .*'lods' must list coarser levels"):
            read_index(tmp_path / "bad")


def test_frustum_keeps_the_boxes_in_view():
    from refpose.render.gl import boxes_in_view, frustum_planes

    cam = make_camera("PINHOLE", 200, 100, [100, 100, 100, 50])  # 90 deg wide, 53 deg high
    pose = Pose.identity()  # at the origin, looking along +z, x right, y down
    boxes = np.array(
        [
            [[-1, -1, 9], [1, 1, 11]],  # ahead
            [[-1, -1, -11], [1, 1, -9]],  # behind
            [[-30, -1, 9], [-20, 1, 11]],  # ahead, 64-72 deg to the left: outside the 45 deg half-width
            [[-14, -1, 9], [-12, 1, 11]],  # 47.5-57 deg to the left: outside, but inside with a 5 deg margin
            [[-1, -1, 500], [1, 1, 502]],  # ahead beyond 400 m
            [[-1, 8, 9], [1, 9, 11]],  # below: 36-45 deg down, outside the 26.6 deg half-height
        ],
        float,
    )
    n, d = frustum_planes(cam, pose)
    assert boxes_in_view(boxes, n, d).tolist() == [True, False, False, False, True, False]
    n, d = frustum_planes(cam, pose, margin_deg=5.0, far=400.0)
    assert boxes_in_view(boxes, n, d).tolist() == [True, False, False, True, False, False]
    # a box 2 m behind the camera is kept when the camera may be 3 m from its pose
    assert boxes_in_view(boxes[1:2] + [0, 0, 8.5], *frustum_planes(cam, pose), grow=3.0).tolist() == [True]
    # the same view from a camera turned and moved: the planes follow the pose
    moved = Pose.look_at([5.0, 0.0, 0.0], [5.0, 10.0, 0.0], up=(0, 0, 1))  # looking along +y
    ahead = np.array([[[4, 9, -1], [6, 11, 1]], [[4, -11, -1], [6, -9, 1]]], float)
    assert boxes_in_view(ahead, *frustum_planes(cam, moved)).tolist() == [True, False]


@pytest.fixture(scope="module")
def textured_block_mesh(block_mesh, tmp_path_factory):
    """The block mesh with a texture (refpose.mvs.texture's files): each face a random patch of a random
    atlas, so that any face drawn from another's texels shows."""
    from refpose.mvs.texture import write_textured_mesh
    from refpose.render import load_mesh

    V, F, C = load_mesh(block_mesh)
    rng = np.random.default_rng(1)
    atlas = rng.integers(0, 256, (256, 512, 3), dtype=np.uint8)
    corner = rng.uniform(0.05, 0.9, (len(F), 1, 2))
    uv = (corner + np.array([[0, 0], [0.04, 0], [0, 0.04]])[None]).astype(np.float32)
    folder = tmp_path_factory.mktemp("textured_blocks")
    write_textured_mesh(folder / "textured.ply", folder / "texture.png", V, F, C, uv, atlas)
    return folder / "textured.ply"


def test_boxes_hidden_behind_a_surface_draw_no_pixel():
    from refpose.render.gl import boxes_hidden

    K = np.array([[100.0, 0, 100], [0, 100.0, 50], [0, 0, 1]])  # 200 x 100 pinhole
    pose = Pose.identity()  # looking along +z
    depth = np.full((100, 200), 10.0, np.float32)  # a wall 10 m ahead ...
    depth[40:60, 150:170] = 0  # ... with a hole in it (no surface)
    boxes = np.array(
        [
            [[-1, -1, 12], [1, 1, 14]],  # behind the wall
            [[-1, -1, 9], [1, 1, 11]],  # through the wall
            [[-1, -1, 10.001], [1, 1, 11]],  # behind it by less than the depth buffer's precision
            [[11.0, -0.5, 20], [12.5, 0.5, 21]],  # behind the wall, seen through the hole (u = 100 + 100 x / z: 152..162)
            [[-1, -1, -5], [1, 1, -3]],  # behind the camera
            [[50, -1, 12], [52, 1, 14]],  # behind the wall's plane, but outside the image
            [[-1, -1, 0.1], [1, 1, 30]],  # reaching behind the near plane
        ],
        float,
    )
    assert boxes_hidden(boxes, K, pose, depth).tolist() == [True, False, False, False, False, False, False]
    # moved: the planes follow the pose (the wall's depth belongs to this camera, the box to the world)
    moved = Pose.look_at([0.0, 0.0, 0.0], [10.0, 0.0, 0.0], up=(0, -1, 0))  # looking along +x
    assert boxes_hidden(
        np.array([[[12, -1, -1], [14, 1, 1]], [[-14, -1, -1], [-12, 1, 1]]], float), K, moved, depth
    ).tolist() == [
        True,
        False,
    ]

    # independently: points inside each box judged hidden, projected, lie behind the surface at their pixel
    rng = np.random.default_rng(0)
    rough = (8 + 4 * rng.random((100, 200))).astype(np.float32)
    rough[10:30, 20:50] = np.nan  # holes
    rough[70:75, 120:190] = 0
    lo = rng.uniform([-12, -6, 5], [12, 6, 40], (400, 3))
    boxes = np.stack([lo, lo + rng.uniform(0.1, 3, (400, 3))], 1)
    hidden = boxes_hidden(boxes, K, pose, rough)
    assert 20 < hidden.sum() < 380  # both kinds occur
    for (a, b), h in zip(boxes, hidden):
        pts = rng.uniform(a, b, (3000, 3))
        pts = np.concatenate([pts, np.stack(np.meshgrid(*zip(a, b), indexing="ij"), -1).reshape(-1, 3)])  # and the corners
        uv = pts[:, :2] / pts[:, 2:] * 100 + [100, 50]
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < 200) & (uv[:, 1] >= 0) & (uv[:, 1] < 100)
        if not h:
            continue
        px = np.floor(uv[inside]).astype(int)
        surface = rough[px[:, 1], px[:, 0]]
        assert np.isfinite(surface).all() and (pts[inside, 2] > surface).all()


@pytest.fixture(scope="module")
def walled_mesh(block_mesh, tmp_path_factory):
    """The block mesh with a 20 m high wall across it at y = -20 (from x = -30 to 30): a view from
    y = -28 towards +y sees the wall, and nothing of what stands behind it."""
    import trimesh

    from refpose.render import load_mesh

    V, F, C = load_mesh(block_mesh)
    wall = trimesh.creation.box(extents=[60, 0.4, 20]).subdivide().subdivide()
    wall.apply_translation([0, -20, 10])
    Vw, Fw = np.asarray(wall.vertices), np.asarray(wall.faces)
    path = tmp_path_factory.mktemp("walled") / "mesh.ply"
    io.write_mesh(
        path, np.concatenate([V, Vw]), np.concatenate([F, Fw + len(V)]), np.concatenate([C, np.full((len(Vw), 3), 0.5)])
    )
    return path


def test_tiles_hidden_behind_the_loaded_ones_are_not_loaded_and_the_rendering_is_the_same(walled_mesh, tmp_path):
    from refpose.render import make_renderer
    from refpose.render.tiles import cut_tiles

    index = cut_tiles(walled_mesh, tmp_path / "tiles", 10.0)
    cam = make_camera("SIMPLE_RADIAL", 320, 240, [220, 160, 120, 0.03])
    whole = make_renderer("pyrender", walled_mesh)
    settings = {"margin_m": 1.0, "margin_deg": 2.0, "far_m": None}
    plain = make_renderer("pyrender", tmp_path / "tiles", tiles={**settings, "occlusion": False})
    culled = make_renderer("pyrender", tmp_path / "tiles", tiles=settings)
    poses = [
        Pose.look_at([0.0, -28.0, 1.7], [3.0, 0.0, 1.5], up=(0, 0, 1)),  # at the wall: what is behind it is hidden
        Pose.look_at([0.3, -27.5, 1.6], [3.5, 0.0, 1.4], up=(0, 0, 1)),  # a small step: nothing to load
        Pose.look_at([0.0, -29.0, 40.0], [0.0, 10.0, 0.0], up=(0, 0, 1)),  # above the wall, looking over it
    ]
    faces, reloads = [], []
    for pose in poses:
        rgb_w, d_w = whole.render(cam, pose)
        for tiled in (plain, culled):
            rgb_t, d_t = tiled.render(cam, pose)
            assert np.array_equal(rgb_w, rgb_t)
            assert np.array_equal(np.isnan(d_w), np.isnan(d_t)) and np.array_equal(d_w[np.isfinite(d_w)], d_t[np.isfinite(d_t)])
        faces.append((plain.faces, culled.faces))
        reloads.append(culled.reloads)
        # every tile loaded reaches in front of the wall's back, or the view passes over the wall
        ymin = np.array([index["tiles"][i]["bounds"][0][1] for i in culled.loaded])
        if pose.center[2] < 20:
            assert (ymin < -19.8).all(), ymin
    assert faces[0][1] < 0.5 * faces[0][0]  # the wall hides most of the view's faces
    assert faces[2][1] > faces[0][1]  # over the wall: more to see
    assert reloads[1] == reloads[0] and reloads[2] > reloads[1]  # the small step loads nothing


@pytest.mark.parametrize("textured", [False, True], ids=["vertex_colours", "texture"])
@pytest.mark.parametrize("backend", ["raycast", "pyrender"])
def test_rendering_from_tiles_equals_the_whole_mesh(block_mesh, textured_block_mesh, tmp_path, backend, textured):
    from refpose.render import make_renderer
    from refpose.render.tiles import cut_tiles

    block_mesh = textured_block_mesh if textured else block_mesh
    index = cut_tiles(block_mesh, tmp_path / "tiles", 10.0)
    assert (index["texture"] is not None) == textured
    cam = make_camera("SIMPLE_RADIAL", 320, 240, [220, 160, 120, 0.03])
    whole = make_renderer(backend, block_mesh)
    # without occlusion culling (with it, the next test): loaded once for the view with its margins
    tiled = make_renderer(
        backend, tmp_path / "tiles", tiles={"margin_m": 1.0, "margin_deg": 2.0, "far_m": None, "occlusion": False}
    )
    poses = [
        Pose.look_at([0.0, -28.0, 1.7], [3.0, 0.0, 1.5], up=(0, 0, 1)),
        Pose.look_at([0.3, -27.5, 1.6], [3.5, 0.0, 1.4], up=(0, 0, 1)),  # a small step: the tiles loaded serve
        Pose.look_at([20.0, 25.0, 2.0], [0.0, 0.0, 0.0], up=(0, 0, 1)),  # far away, turned: loaded anew
    ]
    reloads = []
    for pose in poses:
        rgb_w, d_w = whole.render(cam, pose)
        rgb_t, d_t = tiled.render(cam, pose)
        reloads.append(tiled.reloads)
        assert np.isfinite(d_w).mean() > 0.5
        assert np.array_equal(rgb_w, rgb_t)
        assert np.array_equal(np.isnan(d_w), np.isnan(d_t)) and np.array_equal(d_w[np.isfinite(d_w)], d_t[np.isfinite(d_t)])
        assert 0 < tiled.faces < index["faces"]  # fewer faces than the whole mesh: those behind the camera are not loaded
    assert reloads == [1, 1, 2]
    # not closed: pyrender's EGL clean-up of one renderer ends the display the other uses


def test_a_batch_rendering_from_tiles_gives_the_whole_mesh_outputs(wall_queries, small_mesh, tmp_path):
    from refpose.render.tiles import cut_tiles

    index = cut_tiles(small_mesh, tmp_path / "tiles", 2.0)
    assert len(index["tiles"]) == 16  # the 8 m x 6 m wall on the 2 m grid from multiples of 2 m: x and y -4..4
    conf = RefineConf(renderer="raycast", num_iterations=3)
    tiles = {"margin_m": 0.5, "margin_deg": 2.0, "far_m": None}
    run_batch(wall_queries[:2], small_mesh, conf, tmp_path / "whole")
    run_batch(wall_queries[:2], tmp_path / "tiles", conf, tmp_path / "tiled", tiles=tiles)
    for q in wall_queries[:2]:
        a, b = _read_outputs(tmp_path / "whole", q["wildcard"]), _read_outputs(tmp_path / "tiled", q["wildcard"])
        assert a[0]["status"] == "accepted" and _without_times(a[0]) == _without_times(b[0])
        pd.testing.assert_frame_equal(a[1], b[1])
    # a far limit changes what may be rendered, so the record names it (here beyond the wall: same result)
    run_batch(wall_queries[:1], tmp_path / "tiles", conf, tmp_path / "far", tiles={**tiles, "far_m": 100.0})
    a, c = (
        _read_outputs(tmp_path / "whole", wall_queries[0]["wildcard"]),
        _read_outputs(tmp_path / "far", wall_queries[0]["wildcard"]),
    )
    assert c[0].pop("rendering_approximations") == {"tile_far_m": 100.0}
    assert _without_times(a[0]) == _without_times(c[0])
    from refpose.refine import collect  # and the refinement summary carries it, for that query only

    whole, far = (
        collect([d / batch_file_names(wall_queries[0]["wildcard"])[0]])[1]["queries"]
        for d in (tmp_path / "whole", tmp_path / "far")
    )
    assert "rendering_approximations" not in next(iter(whole.values()))
    assert next(iter(far.values()))["rendering_approximations"] == {"tile_far_m": 100.0}


def test_the_scaling_benchmark_replicates_the_mesh_on_a_grid(tmp_path):
    import open3d as o3d

    from refpose.bench_scale import replicate
    from refpose.render import load_mesh

    # two triangles: 2 m along x, 1 m along y, 0.5 m high (z the smallest extent: the grid is x, y)
    V = np.array([[0, 0, 0], [2, 0, 0], [2, 1, 0.5], [0, 1, 0.5]], float)
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(np.array([[0, 1, 2], [0, 2, 3]])))
    m.vertex_colors = o3d.utility.Vector3dVector(np.full((4, 3), 0.5))
    o3d.io.write_triangle_mesh(str(tmp_path / "m.ply"), m)
    Vr, Fr, _ = load_mesh(replicate(str(tmp_path / "m.ply"), 2, tmp_path / "x4.ply"))
    assert len(Fr) == 8 and len(Vr) == 16
    # copies at offsets -1 and 0 extents: x shifted by -2 or 0, y by -1 or 0, z unchanged
    shifts = {tuple(np.round(Vr[i] - V[0], 6)) for i in range(0, 16, 4)}
    assert shifts == {(-2.0, -1.0, 0.0), (-2.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 0.0)}
    Vg, _, _ = load_mesh(replicate(str(tmp_path / "m.ply"), 2, tmp_path / "x4gap.ply", gap_m=10.0))
    assert {tuple(np.round(Vg[i] - V[0], 6)) for i in range(0, 16, 4)} == {(-12, -11, 0), (-12, 0, 0), (0, -11, 0), (0, 0, 0)}


def test_the_scaling_benchmark_scores_only_accepted_poses_against_the_truth():
    from refpose.bench_scale import truth_errors
    from refpose.poses import Pose

    truth = {q: Pose.identity() for q in "abc"}
    c, s = np.cos(np.radians(0.3)), np.sin(np.radians(0.3))
    turned = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])  # 0.3 degrees about z; centre stays at the origin
    row = {
        "poses": {
            "a": {"status": "accepted", "pose": Pose.from_Rt(np.eye(3), [0.03, 0.0, 0.04]).to_record(center=False)},
            "b": {"status": "accepted", "pose": Pose.from_Rt(turned, np.zeros(3)).to_record(center=False)},
            "c": {"status": "failed", "pose": Pose.from_Rt(np.eye(3), [9.0, 0, 0]).to_record(center=False)},
        }
    }
    t = truth_errors(row, truth)
    assert t["accepted"] == 2 and t["of"] == 3  # the failed pose, 9 m off, is not scored
    np.testing.assert_allclose(t["max"], [0.05, 0.3], atol=1e-9)  # |(0.03, 0, 0.04)| = 0.05 m
    np.testing.assert_allclose(t["median"], [0.025, 0.15], atol=1e-9)
    assert truth_errors({"poses": {"c": row["poses"]["c"]}}, truth) == {"accepted": 0, "of": 1}


def test_the_scaling_benchmark_reports_the_median_of_its_rounds():
    from refpose.bench_scale import _pooled

    rounds = [
        {"label": "tiles", "seconds_per_query": t, "peak_rss_gb": m, "faces_loaded": 7, "poses": {"q": p}}
        for t, m, p in ((5.0, 1.5, 1), (9.0, 1.4, 1), (6.0, 1.6, 1))
    ]
    row = _pooled(rounds)
    assert row["seconds_per_query"] == 6.0 and row["peak_rss_gb"] == 1.5 and row["faces_loaded"] == 7
    assert [r["seconds_per_query"] for r in row["rounds"]] == [5.0, 9.0, 6.0] and row["same_poses_every_round"]
    rounds[1]["poses"] = {"q": 2}
    assert not _pooled(rounds)["same_poses_every_round"]


def test_the_scaling_benchmark_pairs_each_case_with_its_exact_case_and_its_own_rounds():
    import argparse

    from refpose.bench_scale import _ratios, exact_of, variants

    labels = [v for v, _ in variants(argparse.Namespace(far_m=60.0, lod_px=[4.0]))]
    assert {v: exact_of(v) for v in labels} == {
        "whole mesh": "whole mesh",
        "tiles": "tiles",
        "tiles, occlusion": "tiles, occlusion",
        "tiles, far 60 m": "tiles",
        "tiles, occlusion, far 60 m": "tiles, occlusion",
        "tiles, LOD 4 px": "tiles",
        "tiles, occlusion, LOD 4 px": "tiles, occlusion",
    }
    # round by round: a round missing from the reference (its case failed) is left out, not shifted
    big = [{"round": 0, "t": 6.0}, {"round": 1, "t": 9.0}, {"round": 2, "t": 4.0}]
    small = [{"round": 0, "t": 5.0}, {"round": 2, "t": 4.0}]
    assert _ratios(big, small, "t") == [1.2, 1.0]


def test_coarser_levels_have_fewer_faces_in_the_tile_box_and_load_by_their_projected_size(block_mesh, tmp_path):
    """Levels of detail (refpose.render.tiles): each kept level has < 0.7 of the finer level's faces and
    stays in the tile's box; a tile loads at the coarsest level whose voxel projects to at most lod_px
    pixels at the box's nearest point (computed here by clamping the camera centre into the box); with a
    negligible lod_px the rendering is the whole mesh's; a camera that comes near loads finer levels."""
    from refpose.render import load_mesh, make_renderer
    from refpose.render.tiles import TiledRenderer, cut_tiles, read_index

    index = cut_tiles(block_mesh, tmp_path / "tiles", 10.0, lod_voxel_m=2.0, lod_levels=3)
    read_index(tmp_path / "tiles")
    assert index["lod_voxel_m"] == 2.0 and any(t["lods"] for t in index["tiles"])
    for t in index["tiles"]:
        faces = [t["faces"]] + [x["faces"] for x in t["lods"]]
        assert all(b < 0.7 * a for a, b in zip(faces, faces[1:]))
        assert [x["voxel_m"] for x in t["lods"]] == sorted(x["voxel_m"] for x in t["lods"])
        assert set(x["voxel_m"] for x in t["lods"]) <= {2.0, 4.0, 8.0}
        lo, hi = np.asarray(t["bounds"])  # the box of every level
        V0 = load_mesh(tmp_path / "tiles" / t["file"])[0]
        assert (V0 >= lo).all() and (V0 <= hi).all()
        for x in t["lods"]:
            V, F, _ = load_mesh(tmp_path / "tiles" / x["file"])
            assert len(F) == x["faces"] and (V >= lo - 1e-9).all() and (V <= hi + 1e-9).all()
    # one voxel grid for the whole mesh: every coarse face of a tile is a face of the whole mesh pooled at
    # that voxel (Open3D's clustering of the whole block mesh, computed here), so tiles at the same level
    # meet at the same vertices, without cracks; and every pooled face is in one tile
    from collections import Counter

    import open3d as o3d

    whole_mesh = o3d.io.read_triangle_mesh(str(block_mesh))
    for v in (2.0, 4.0, 8.0):
        pooled = whole_mesh.simplify_vertex_clustering(v, o3d.geometry.SimplificationContraction.Average)
        Vp, Fp = np.asarray(pooled.vertices), np.asarray(pooled.triangles)
        faces_p = [tuple(sorted(map(tuple, f))) for f in Vp[Fp].round(6)]
        seen = []
        for t in index["tiles"]:
            for x in (x for x in t["lods"] if x["voxel_m"] == v):
                Vt, Ft, _ = load_mesh(tmp_path / "tiles" / x["file"])
                seen += [tuple(sorted(map(tuple, f))) for f in Vt[Ft].round(6)]
        assert seen and not Counter(seen) - Counter(faces_p)  # each at most as often as the pooled mesh has it
    cam = make_camera("PINHOLE", 320, 240, [220, 220, 160, 120])
    pose = Pose.look_at([0.0, -28.0, 1.7], [3.0, 0.0, 1.5], up=(0, 0, 1))
    tiled = TiledRenderer(tmp_path / "tiles", "raycast", {"margin_m": 1.0, "margin_deg": 2.0, "far_m": None, "lod_px": 20.0})
    levels = tiled.tiles_for(cam, pose, margin=False)
    for i, level in levels.items():
        lo, hi = np.asarray(index["tiles"][i]["bounds"])
        d = np.linalg.norm(np.clip(pose.center, lo, hi) - pose.center)
        allowed = [k + 1 for k, x in enumerate(index["tiles"][i]["lods"]) if 220 * x["voxel_m"] / d <= 20.0] if d > 0 else []
        assert level == max(allowed, default=0)
    assert max(levels.values()) >= 2 and min(levels.values()) == 0  # far tiles coarse, the nearest in full
    whole = make_renderer("raycast", block_mesh)
    exact = TiledRenderer(tmp_path / "tiles", "raycast", {"margin_m": 1.0, "margin_deg": 2.0, "far_m": None, "lod_px": 1e-6})
    rgb_w, d_w = whole.render(cam, pose)
    rgb_e, d_e = exact.render(cam, pose)
    assert np.array_equal(rgb_w, rgb_e) and np.array_equal(np.isnan(d_w), np.isnan(d_e))
    rgb_l, d_l = tiled.render(cam, pose)
    assert tiled.faces < 0.8 * exact.faces
    both = np.isfinite(d_w) & np.isfinite(d_l)
    assert both.mean() > 0.9 * np.isfinite(d_w).mean()
    assert np.median(np.abs(d_l[both] - d_w[both]) / d_w[both]) < 0.01
    # the camera walks up to a tile that was coarse: it loads again, finer
    far_tile = max(levels, key=levels.get)
    lo, hi = np.asarray(index["tiles"][far_tile]["bounds"])
    target = (lo + hi) / 2
    near = Pose.look_at(target + [0.0, -12.0, 2.0], target, up=(0, 0, 1))
    before, reads, kept = tiled.reloads, tiled.tile_reads, dict(tiled.loaded)
    tiled.render(cam, near)
    assert tiled.reloads == before + 1 and tiled.loaded[far_tile] < levels[far_tile]
    # a reload reads only the tiles (levels) it did not hold
    assert tiled.tile_reads - reads == sum(kept.get(i) != lv for i, lv in tiled.loaded.items())
    reads, kept = exact.tile_reads, dict(exact.loaded)
    exact.render(cam, Pose.look_at([0.0, -28.0, 1.7], [-20.0, 0.0, 1.5], up=(0, 0, 1)))  # turned 40 deg where it stands
    new_tiles = sum(i not in kept for i in exact.loaded)
    assert exact.reloads == 2 and exact.tile_reads - reads == new_tiles < len(exact.loaded)
