"""The two renderer backends of the refinement (refpose.render): same mesh, same pose, same depth."""

import numpy as np
import pytest

from refpose import io
from refpose.errors import InputError
from refpose.render import make_renderer


def test_pyrender_and_raycast_agree(tiny_dataset):
    cams = io.read_cameras(tiny_dataset / "db_intrinsics.txt")
    truth = io.read_poses(tiny_dataset / "ground_truth" / "poses.txt")
    mesh = tiny_dataset / "ground_truth" / "mesh.ply"
    ras, ray = make_renderer("pyrender", mesh), make_renderer("raycast", mesh)
    for name in ["db/0001.jpg", "db/0008.jpg", "db/0014.jpg"]:
        rgb_a, da = ras.render(cams[name], truth[name])
        rgb_b, db = ray.render(cams[name], truth[name])
        assert rgb_a.shape == rgb_b.shape == (cams[name].height, cams[name].width, 3) and da.shape == db.shape
        both = np.isfinite(da) & np.isfinite(db)
        assert both.mean() > 0.7, name
        err = np.abs(da - db)[both]
        assert np.mean(err < 0.01) >= 0.99, (name, np.mean(err < 0.01))
        # and the ray-cast depth is the truth's (written by the generator, ray cast independently)
        gt = np.load(tiny_dataset / "ground_truth" / "depth" / name.replace(".jpg", ".npz"))["depth"]
        ok = np.isfinite(db) & np.isfinite(gt) & (gt > 0)
        assert np.mean(np.abs(db[ok] - gt[ok]) < 0.01) > 0.99


def test_unreadable_mesh_is_an_input_error(tmp_path):
    bad = tmp_path / "mesh.ply"
    bad.write_text("ply\nnot really\n")
    with pytest.raises(InputError, match="mesh.ply"):
        make_renderer("raycast", bad)
    with pytest.raises(ValueError, match="unknown renderer"):
        make_renderer("vulkan", bad)


def test_truncated_mesh_is_named_by_the_renderer(tmp_path):
    import open3d as o3d

    sphere = o3d.geometry.TriangleMesh.create_sphere(1.0, 20)
    good = tmp_path / "good.ply"
    o3d.io.write_triangle_mesh(str(good), sphere)
    half = tmp_path / "half.ply"
    half.write_bytes(good.read_bytes()[: int(good.stat().st_size * 0.95)])
    with pytest.raises(InputError, match=r"half.ply: truncated or corrupt: its header declares \d+ faces"):
        make_renderer("raycast", half)


def test_indexed_primitives_keep_indices_beyond_float32_precision():
    """pyrender's indices setter stores float32 (exact below 2^24): refpose keeps uint32, exactly."""
    from refpose.render import indexed_primitive

    V = np.zeros((4, 3))
    F = np.array([[0, 1, 2], [2**24 + 1, 2**24 + 3, 2**25 - 1]], np.int64)  # the indices only, no draw
    prim = indexed_primitive(V, F, np.full((4, 3), 0.5))
    assert prim.indices.dtype == np.uint32 and np.array_equal(prim.indices, F)
    assert int(np.float32(2**24 + 1)) != 2**24 + 1  # what pyrender's own float32 storage would have lost


def test_face_chunks_partition_the_faces_into_compact_groups():
    from refpose.render import face_chunks

    rng = np.random.default_rng(0)
    x = rng.uniform(0, 100, 5000)  # faces along a 100 m strip, 1 m wide
    V = np.stack([np.repeat(x, 3) + np.tile([0, 0.1, 0], 5000), np.tile([0, 0, 0.1], 5000), rng.uniform(0, 1, 15000)], 1)
    F = np.arange(15000).reshape(-1, 3)
    chunks = face_chunks(V, F, 700)
    together = np.concatenate(chunks)
    assert np.array_equal(np.sort(together), np.arange(5000))  # every face once
    assert all(0 < len(c) <= 700 for c in chunks) and len(chunks) == 8  # halved three times: 625 each
    assert all(np.array_equal(c, np.sort(c)) for c in chunks)  # face order kept within a chunk
    # split along the strip: the chunks' stretches of it do not overlap
    spans = sorted((x[c].min(), x[c].max()) for c in chunks)
    assert all(a[1] <= b[0] for a, b in zip(spans, spans[1:]))
    assert [len(c) for c in face_chunks(V, F, 5000)] == [5000]
    assert face_chunks(V, F[:0], 700) == []  # no face, no chunk


def test_culled_chunks_render_what_the_whole_mesh_renders(monkeypatch):
    """The pyrender renderer draws only the chunks in view: the same colour and depth as drawing every
    face in one chunk, with vertex colours and with a texture on two thirds of the faces. The surface
    is a height field, no two faces overlapping (where faces coincide, the one drawn first shows: the
    order of drawing would matter, as it does for one chunk)."""
    import refpose.render as rr
    from refpose.cameras import make_camera
    from refpose.poses import Pose

    rng = np.random.default_rng(1)
    n = 120  # a 60 m x 60 m terrain, 0.5 m cells
    x, y = np.meshgrid(np.linspace(-30, 30, n), np.linspace(-30, 30, n))
    V = np.stack([x.ravel(), y.ravel(), rng.uniform(0, 0.3, n * n)], 1)
    k = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None]).ravel()
    F = np.concatenate([np.stack([k, k + 1, k + n], 1), np.stack([k + 1, k + n + 1, k + n], 1)])
    C = rng.uniform(0, 1, (len(V), 3))
    uv = rng.uniform(0.1, 0.9, (len(F), 3, 2)).astype(np.float32)
    uv[::3] = np.nan  # these faces in vertex colours
    atlas = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    camera = make_camera("SIMPLE_RADIAL", 320, 240, [250.0, 160, 120, 0.01])
    poses = [
        Pose.look_at([cx, cy, 2.0], [tx, ty, 0.0])
        for cx, cy, tx, ty in [(-20, -20, 0, 0), (0, 0, 10, 3), (25, -5, 20, 10), (0, 0, 0.1, 0)]
    ]

    def renders(texture, chunk_faces):
        monkeypatch.setattr(rr, "CHUNK_FACES", chunk_faces)
        r = rr.PyrenderRenderer(V, F, C, texture)  # one at a time: closing one EGL context ends the display
        try:
            out = [(*r.render(camera, pose), r.drawn) for pose in poses]
        finally:
            r.close()
        return len(r.nodes), out

    for texture in (None, (uv, atlas)):
        (n_whole, whole), (n_chunks, chunked) = renders(texture, len(F)), renders(texture, len(F) // 16 + 1)
        assert n_whole == 1 and n_chunks == 16  # halved four times
        for k, ((rgb_a, da, _), (rgb_b, db, _)) in enumerate(zip(whole, chunked)):
            assert np.isfinite(da).mean() > 0.3, k
            assert np.array_equal(rgb_a, rgb_b) and np.array_equal(da, db, equal_nan=True), k
        assert min(c[2] for c in chunked) < 8, [c[2] for c in chunked]  # most chunks were outside some views


def test_coincident_faces_show_the_part_drawn_first_in_any_process_history():
    """Two squares at the same place, red and blue, as two parts: the one drawn first wins the depth
    test, and which one that is follows the parts' order, not the process's allocation history
    (pyrender iterates its mesh nodes as a set of objects, an order of their addresses)."""
    import refpose.render as rr
    from refpose.cameras import make_camera
    from refpose.poses import Pose

    V = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    red, blue = np.tile([1.0, 0, 0], (4, 1)), np.tile([0, 0, 1.0], (4, 1))
    parts = {"red": (V, F, red, None), "blue": (V, F, blue, None)}
    camera = make_camera("PINHOLE", 64, 48, [40.0, 40.0, 32, 24])
    pose = Pose.look_at([0.0, 0.0, 3.0], [0.0, 0.0, 0.0], up=(0, 1, 0))
    r = rr.PyrenderRenderer(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3)))
    try:
        seen = {}
        for order in (["red", "blue"], ["blue", "red"]):
            colours = set()
            for attempt in range(6):
                junk = [object() for _ in range(37 * attempt)]  # other addresses for the next nodes
                r.set_parts([], parts.get)
                r.set_parts(order, parts.get)
                rgb, depth = r.render(camera, pose)
                centre = rgb[16:32, 24:40].reshape(-1, 3)
                assert np.isfinite(depth[16:32, 24:40]).all() and (centre == centre[0]).all()
                colours.add(tuple(centre[0]))
                del junk
            assert len(colours) == 1, (order, colours)  # the same every time
            seen[order[0]] = colours.pop()
        assert seen["red"] != seen["blue"]  # the order decides
        assert {seen["red"], seen["blue"]} == {(255, 0, 0), (0, 0, 255)}

        # a part that fails to load leaves the renderer as it was; set_mesh replaces what is drawn
        def load(key):
            if key == "bad":
                raise OSError("unreadable tile")
            return parts[key]

        r.set_parts(["red"], load)
        with pytest.raises(OSError, match="unreadable"):
            r.set_parts(["blue", "bad"], load)
        assert list(r.parts) == ["red"] and tuple(r.render(camera, pose)[0][24, 32]) == (255, 0, 0)
        r.set_mesh(V, F, blue)
        assert tuple(r.render(camera, pose)[0][24, 32]) == (0, 0, 255) and len(r.parts) == 1
        r.set_mesh(V, F, red)
        assert tuple(r.render(camera, pose)[0][24, 32]) == (255, 0, 0) and len(r.parts) == 1
    finally:
        r.close()
