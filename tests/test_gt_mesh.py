"""The mesh evaluation against the true surface (refpose.gt.mesh, rule gt_mesh) on a scene built in closed
form: a ground square and a wall above it; the reconstruction has the ground exact and the wall moved 30 cm
towards the cameras, so every figure follows from the geometry."""

import json

import numpy as np
import open3d as o3d
import pytest

from refpose.cameras import make_camera
from refpose.figures import mesh_error_map
from refpose.gt.mesh import evaluate
from refpose.poses import Pose

GROUND = [[-10, 0, 0], [10, 0, 0], [10, 20, 0], [-10, 20, 0]]  # 400 m²
WALL = [[-10, 10, 1], [10, 10, 1], [10, 10, 5], [-10, 10, 5]]  # 80 m², facing the cameras at y = 0
SHIFT = 0.30  # metres: the reconstructed wall's offset towards the cameras


def _write(path, quads):
    V, F = [], []
    for q in quads:
        k = len(V)
        V += q
        F += [[k, k + 1, k + 2], [k, k + 2, k + 3]]
    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.array(V, float)), o3d.utility.Vector3iVector(np.array(F, np.int32))
    )
    mesh.vertex_colors = o3d.utility.Vector3dVector(np.full((len(V), 3), 0.5))
    assert o3d.io.write_triangle_mesh(str(path), mesh)
    return path


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("gtmesh")
    truth = _write(d / "truth.ply", [GROUND, WALL])
    moved = [[x, y - SHIFT, z] for x, y, z in WALL]
    rec = _write(d / "rec.ply", [GROUND, moved])
    classes = d / "surface_classes.json"
    classes.write_text(json.dumps({"classes": ["ground", "facade"], "face_class": [0, 0, 1, 1]}))
    cam = make_camera("PINHOLE", 640, 480, [400.0, 400.0, 320.0, 240.0])
    names = ["a", "b"]
    poses = {n: Pose.look_at([x, 0.5, 1.6], [x, 10.0, 2.0]) for n, x in zip(names, (-1.0, 1.0))}
    samples = {}
    rep = evaluate(truth, rec, {n: cam for n in names}, poses, names, surface_classes=classes, n_samples=60_000, samples=samples)
    return rep, samples, d


def test_accuracy_by_class_locates_the_moved_wall(scene):
    rep, _, _ = scene
    acc = rep["accuracy_by_class"]
    wall_share = 80 / 480  # the wall's share of the reconstruction's area
    assert acc["facade"]["mesh_share"] == pytest.approx(wall_share, abs=0.01)
    assert acc["ground"]["mesh_share"] == pytest.approx(1 - wall_share, abs=0.01)
    # every wall sample lies SHIFT from the true wall (1 m or more from the ground), every ground sample on it
    assert acc["facade"]["p90_m"] == pytest.approx(SHIFT, abs=1e-3)
    assert acc["facade"]["beyond_10cm"] == 1.0 and acc["facade"]["share_of_beyond_10cm"] == 1.0
    assert acc["ground"]["p90_m"] < 1e-3 and acc["ground"]["beyond_10cm"] == 0.0
    assert rep["accuracy_beyond_10cm"] == pytest.approx(wall_share, abs=0.01)
    # the whole mesh: the wall is a sixth of it, so p90 falls on the wall and the median on the ground
    assert rep["accuracy_p90_m"] == pytest.approx(SHIFT, abs=1e-3) and rep["accuracy_median_m"] < 1e-3


def test_completeness_misses_the_seen_wall_only(scene):
    rep, samples, _ = scene
    comp = rep["completeness_10cm_by_class"]
    assert comp["facade"] == 0.0 and comp["ground"] == 1.0
    assert rep["seen_share_by_class"]["facade"] > 0.3  # the cameras look at the wall
    # the samples behind the figure: the seen true ones with their distance to the mesh
    T, dist = samples["true"], samples["distance"]
    assert len(T) == rep["true_samples_seen_by_2_db_images"] and len(dist) == len(T)
    on_wall = np.abs(T[:, 1] - 10) < 1e-6
    np.testing.assert_allclose(dist[on_wall], SHIFT, atol=1e-3)
    assert np.all(dist[~on_wall] < 1e-3)
    assert len(samples["mesh"]) == len(samples["accuracy"]) == 60_000


def test_error_map_is_a_png(scene):
    rep, samples, d = scene
    out = d / "mesh_errors.png"
    mesh_error_map(samples, out, "test", tolerance_m=0.10)
    import cv2

    img = cv2.imread(str(out))
    assert img is not None and img.shape[1] == 1500 and img.shape[0] == 520  # 15 × 5.2 in at 100 dpi
    # the left panel shows the wall's cells dark (all beyond 10 cm) and the ground's light: not a blank figure
    assert img.std() > 20
