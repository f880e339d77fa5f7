"""The synthetic day/night dataset: ground truth checked independently of the generator."""

import hashlib

import numpy as np
import open3d as o3d
import pytest

from refpose import io
from refpose.dataset import load_dataset
from refpose.poses import pose_difference


def sample_surface(mesh_path, n, seed=0):
    """Area-uniform points on a triangle mesh (own sampling, not Open3D's)."""
    mesh = o3d.io.read_triangle_mesh(str(mesh_path))
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    rng = np.random.default_rng(seed)
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    idx = rng.choice(len(F), n, p=area / area.sum())
    s, r = np.sqrt(rng.random(n)), rng.random(n)
    X = (1 - s)[:, None] * V[F[idx, 0]] + (s * (1 - r))[:, None] * V[F[idx, 1]] + (s * r)[:, None] * V[F[idx, 2]]
    return mesh, X


def test_layout_is_complete_and_consistent(tiny_dataset):
    ds = load_dataset(tiny_dataset)
    s = ds.summary()
    assert s["db_images"] == 16 and s["queries"] == 3 and s["day_night_pairs"] == 2 and s["initial_poses"] == 1
    assert s["sequence_frames"] == 4 and s["extra_day_images"] == 2
    assert s["queries_without_initialisation"] == []
    gt = io.read_poses(tiny_dataset / "ground_truth" / "poses.txt")
    assert set(gt) == set(ds.db) | set(ds.extra) | set(ds.sequences) | set(ds.queries)
    # scale reference: the true database camera centres
    for n, c in ds.scale_reference.items():
        np.testing.assert_allclose(c, gt[n].center, atol=1e-9)
    # initial poses: the truth perturbed like a human annotation (0.3-3 m, 1-5 deg)
    for n, p in ds.initial.items():
        dpos, drot = pose_difference(p, gt[n])
        assert 0.3 - 1e-6 <= dpos <= 3 + 1e-6 and 1 - 1e-6 <= drot <= 5 + 1e-6
    # extra day photos are taken beside their night query (within 0.5 m and a few degrees)
    for q, d in ds.pairs:
        dpos, drot = pose_difference(gt[q], gt[d])
        assert dpos <= 0.5 + 1e-9 and drot <= 4 + 1e-6
    for name, cam in ds.queries.items():
        img = io.read_image(ds.images / name)
        assert img.shape == (cam.height, cam.width, 3)


def test_depth_maps_agree_with_mesh_projected_through_gt_poses(tiny_dataset):
    """Points sampled on ground_truth/mesh.ply, projected with ground_truth/poses.txt and the
    intrinsics files (pycolmap, distortion included), land where the rendered depth map has the
    same depth: <= 1 cm at >= 99 % of the visible samples that lie on a smooth part of the map."""
    root = tiny_dataset
    mesh, X = sample_surface(root / "ground_truth" / "mesh.ply", 300_000)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    poses = io.read_poses(root / "ground_truth" / "poses.txt")
    cams = io.read_cameras(root / "db_intrinsics.txt") | io.read_cameras(root / "queries_with_intrinsics.txt")
    n_ok = n_good = n_vis = 0
    for name, pose in poses.items():
        cam = cams[name]
        D = np.load(root / "ground_truth" / "depth" / (name.rsplit(".", 1)[0] + ".npz"))["depth"]
        assert D.shape == (cam.height, cam.width)
        Xc = pose.transform(X)
        front = Xc[:, 2] > 0.3
        uv = np.asarray(cam.img_from_cam(Xc[front]))
        inside = (uv[:, 0] > 1) & (uv[:, 1] > 1) & (uv[:, 0] < cam.width - 1) & (uv[:, 1] < cam.height - 1)
        # radial distortion folds rays from outside the field of view back into the image: keep
        # only points whose pixel maps back to their own ray
        back = np.asarray(cam.cam_from_img(uv))
        inside &= np.linalg.norm(back - Xc[front][:, :2] / Xc[front][:, 2:3], axis=1) < 1e-4
        Xw, uv, z = X[front][inside], uv[inside], Xc[front][inside][:, 2]
        # visible: nothing on the segment from the camera centre to the point
        d = Xw - pose.center
        dist = np.linalg.norm(d, axis=1)
        rays = np.concatenate([np.broadcast_to(pose.center, d.shape), d / dist[:, None]], 1).astype(np.float32)
        vis = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy() > dist - 3e-3
        uv, z = uv[vis], z[vis]
        n_vis += len(z)
        # bilinear interpolation of inverse depth (exact on planes) where the 2x2 neighbourhood is
        # one plane; samples at depth edges and creases cannot be compared at sub-pixel level
        x, y = uv[:, 0] - 0.5, uv[:, 1] - 0.5
        x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
        ax, ay = x - x0, y - y0
        Q = np.stack([D[y0, x0], D[y0, x0 + 1], D[y0 + 1, x0], D[y0 + 1, x0 + 1]], 1)
        inv = 1 / np.where(Q > 0, Q, 1)
        smooth = (Q.min(1) > 0) & (Q.max(1) - Q.min(1) < 0.05 * Q.min(1) + 0.02)
        smooth &= np.abs(inv[:, 0] + inv[:, 3] - inv[:, 1] - inv[:, 2]) < 2e-3 * inv.mean(1)
        est = 1 / ((1 - ax) * (1 - ay) * inv[:, 0] + ax * (1 - ay) * inv[:, 1] + (1 - ax) * ay * inv[:, 2] + ax * ay * inv[:, 3])
        err = np.abs(est - z)[smooth]
        assert np.mean(err < 0.01) >= 0.97, name
        n_ok += smooth.sum()
        n_good += (err < 0.01).sum()
    assert n_vis > 50_000
    assert n_ok / n_vis >= 0.9  # few samples sit on depth edges or creases
    assert n_good / n_ok >= 0.99


def test_truth_renderer_uses_colmap_pixel_convention():
    """pyrender's depth (one MSAA sample per pixel) matches ray casting through COLMAP pixel
    centres to within that sample's sub-pixel offset: the OpenGL camera set-up (pose flip,
    principal point, y axis) is the one COLMAP's model describes."""
    from refpose.synthetic.render import TruthRenderer
    from refpose.synthetic.scene import _rng
    from refpose.synthetic.shots import view_pose
    from refpose.synthetic.town import PRESETS, build_town

    town = build_town(PRESETS["tiny"][0], _rng(3, "town"))
    r = TruthRenderer(town)
    K = np.array([[300, 0, 200], [0, 300, 150], [0, 0, 1.0]])
    pose = view_pose(np.array([0, -3.0, 1.6]), 70, 8, 0)
    _, d_gl = r._raster("albedo", K, 400, 300, pose)
    best = np.inf
    for du in np.linspace(-0.5, 0.5, 9):
        for dv in np.linspace(-0.5, 0.5, 9):
            K2 = K.copy()
            K2[0, 2] -= du
            K2[1, 2] -= dv
            t, _, _, hit = r.geometry(K2, 400, 300, pose)
            m = hit & (d_gl > 0)
            best = min(best, float(np.median(np.abs(t[m] - d_gl[m]))))
    r.close()
    assert best < 1e-4  # 0.1 mm at some offset within +-0.5 px


def test_images_are_day_and_night(tiny_dataset):
    ds = load_dataset(tiny_dataset)
    day = [io.read_image(ds.images / n).mean() for n in ds.db]
    night = [io.read_image(ds.images / n).mean() for n in ds.queries]
    assert max(night) < min(day) and np.median(night) < 0.55 * np.median(day)
    # night images are noisy: high-frequency energy relative to their brightness
    import cv2

    img = io.read_image(ds.images / next(iter(ds.queries)), grayscale=True).astype(np.float32)
    noise = np.std(img - cv2.GaussianBlur(img, (0, 0), 2))
    assert noise > 1.0


def test_distortion_in_files_round_trips_through_pycolmap(tiny_dataset):
    cams = io.read_cameras(tiny_dataset / "db_intrinsics.txt")
    for cam in cams.values():
        assert cam.model.name == "SIMPLE_RADIAL" and cam.params[3] != 0
        uv = np.array([[0.5, 0.5], [cam.width - 0.5, cam.height - 0.5], [cam.width / 2, 10.0]])
        rays = np.asarray(cam.cam_from_img(uv))
        np.testing.assert_allclose(np.asarray(cam.img_from_cam(np.c_[rays, np.ones(3)])), uv, atol=1e-6)


def _digest(root):
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file():
            out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.mark.slow
def test_same_seed_gives_identical_files(tiny_dataset, tmp_path):
    """The same seed gives the same files, also rendered by 2 processes (the fixture renders on 1)."""
    from refpose.synthetic.scene import synthesize

    synthesize(tmp_path / "again", preset="tiny", seed=1, save_depth=True, threads=2)
    a, b = _digest(tiny_dataset), _digest(tmp_path / "again")
    assert a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []
    synthesize(tmp_path / "other", preset="tiny", seed=2)
    assert _digest(tmp_path / "other")["ground_truth/poses.txt"] != a["ground_truth/poses.txt"]


def test_unknown_preset_is_clear(tmp_path):
    from refpose.synthetic.scene import synthesize

    with pytest.raises(ValueError, match="unknown synthetic preset 'huge'; known: default, tiny"):
        synthesize(tmp_path / "x", preset="huge")


def test_surface_classes_label_the_true_mesh(tiny_dataset):
    """Every face of the true mesh has a class; the geometry agrees: ground faces are horizontal, facades
    vertical, and two triangles per blank weak wall are weak facades."""
    import json

    import open3d as o3d

    gt = tiny_dataset / "ground_truth"
    lab = json.loads((gt / "surface_classes.json").read_text())
    mesh = o3d.io.read_triangle_mesh(str(gt / "mesh.ply"))
    mesh.compute_triangle_normals()
    n = np.asarray(mesh.triangle_normals)
    cls = np.array([lab["classes"][i] for i in lab["face_class"]])
    assert len(cls) == len(mesh.triangles)
    assert np.all(np.abs(n[cls == "ground"][:, 2]) > 0.99) and (cls == "ground").any()
    facades = (cls == "facade") | (cls == "facade_weak")
    assert np.all(np.abs(n[facades][:, 2]) < 0.01)
    weak_walls = json.loads((tiny_dataset / "scene.json").read_text())["weak_walls"]
    assert (cls == "facade_weak").sum() == 2 * weak_walls > 0
