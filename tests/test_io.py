"""File formats: round trips and errors that name file, line and problem."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from refpose import io
from refpose.cameras import make_camera, model_names, num_params
from refpose.errors import InputError
from refpose.poses import Pose, pose_difference

names = st.lists(st.from_regex(r"[a-z]{1,6}(/[a-z0-9]{1,6}){0,2}\.jpg", fullmatch=True), min_size=1, max_size=6, unique=True)
quats = st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1)
vecs = st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=3, max_size=3)


@settings(suppress_health_check=[HealthCheck.function_scoped_fixture], max_examples=40)
@given(names, st.data())
def test_pose_file_round_trip(tmp_path, ns, data):
    poses = {n: Pose(data.draw(quats), data.draw(vecs)) for n in ns}
    p = tmp_path / "poses.txt"
    io.write_poses(p, poses, header="test")
    back = io.read_poses(p)
    assert list(back) == list(poses)
    for n in poses:
        np.testing.assert_array_equal(back[n].t, poses[n].t)  # repr() round-trips floats exactly
        assert pose_difference(back[n], poses[n])[1] < 1e-6


def test_pose_file_comments_and_blank_lines(tmp_path):
    p = tmp_path / "p.txt"
    p.write_text("# header\n\nq/a.jpg 1 0 0 0 1 2 3  # trailing comment\n")
    poses = io.read_poses(p)
    np.testing.assert_array_equal(poses["q/a.jpg"].t, [1, 2, 3])


@pytest.mark.parametrize(
    "line, problem",
    [
        ("a.jpg 1 0 0 0 1 2", "expected 8 fields"),
        ("a.jpg 1 0 0 x 1 2 3", "'x' is not a number"),
        ("a.jpg 2 0 0 0 1 2 3", "not a unit quaternion"),
        ("a.jpg 1 0 0 0 1 nan 3", "not finite"),
        ("/abs.jpg 1 0 0 0 1 2 3", "relative path"),
    ],
)
def test_malformed_pose_line_names_file_and_line(tmp_path, line, problem):
    p = tmp_path / "poses.txt"
    p.write_text("# comment\nok.jpg 1 0 0 0 0 0 0\n" + line + "\n")
    with pytest.raises(InputError) as e:
        io.read_poses(p)
    assert e.value.line == 3
    assert str(e.value).startswith(f"{p}:3: ")
    assert problem in str(e.value)


def test_duplicate_names(tmp_path):
    p = tmp_path / "poses.txt"
    p.write_text("a.jpg 1 0 0 0 0 0 0\nb.jpg 1 0 0 0 0 0 0\na.jpg 1 0 0 0 0 0 0\n")
    with pytest.raises(InputError, match=r"poses.txt:3: duplicate image name 'a.jpg' \(first on line 1\)"):
        io.read_poses(p)


def test_missing_file_is_clear(tmp_path):
    with pytest.raises(InputError, match="nothere.txt: file not found"):
        io.read_poses(tmp_path / "nothere.txt")


@pytest.mark.parametrize("model", model_names())
def test_every_colmap_model_round_trips(tmp_path, model):
    n = num_params(model)
    params = [float(100 + i) if i < 3 else 0.01 * i for i in range(n)]
    cams = {"query/night/a.jpg": make_camera(model, 640, 480, params)}
    p = tmp_path / "q.txt"
    io.write_queries_with_intrinsics(p, cams)
    back = io.read_queries_with_intrinsics(p)["query/night/a.jpg"]
    assert back.model.name == model and (back.width, back.height) == (640, 480)
    np.testing.assert_array_equal(np.asarray(back.params), params)


def test_unknown_camera_model(tmp_path):
    p = tmp_path / "q.txt"
    p.write_text("a.jpg SIMPLE_RADIAL 640 480 500 320 240 0.01\nb.jpg FISHEYE_PRO 640 480 500 320 240\n")
    with pytest.raises(InputError, match=r"q.txt:2: image 'b.jpg': unknown camera model 'FISHEYE_PRO'"):
        io.read_cameras(p)


def test_wrong_parameter_count(tmp_path):
    p = tmp_path / "q.txt"
    p.write_text("a.jpg SIMPLE_RADIAL 640 480 500 320 240\n")
    with pytest.raises(InputError, match=r"q.txt:1: .*SIMPLE_RADIAL takes 4 parameters \(f, cx, cy, k\), got 3"):
        io.read_cameras(p)


def test_pairs_lists_and_scale_reference(tmp_path):
    io.write_pairs(tmp_path / "pairs.txt", [("q/1.jpg", "d/1.jpg"), ("q/2.jpg", "d/2.jpg")])
    assert io.read_pairs(tmp_path / "pairs.txt") == [("q/1.jpg", "d/1.jpg"), ("q/2.jpg", "d/2.jpg")]
    io.write_image_list(tmp_path / "l.txt", ["a.jpg", "b/c.jpg"])
    assert io.read_image_list(tmp_path / "l.txt") == ["a.jpg", "b/c.jpg"]
    io.write_scale_reference(tmp_path / "s.txt", {"a.jpg": [1.5, -2, 3e-3]})
    np.testing.assert_array_equal(io.read_scale_reference(tmp_path / "s.txt")["a.jpg"], [1.5, -2, 3e-3])
    (tmp_path / "bad.txt").write_text("q/1.jpg d/1.jpg extra\n")
    with pytest.raises(InputError, match="bad.txt:1: expected 2 fields"):
        io.read_pairs(tmp_path / "bad.txt")


def test_missing_image_names_list_line_and_image(tmp_path):
    (tmp_path / "images" / "db").mkdir(parents=True)
    (tmp_path / "images" / "db" / "1.jpg").write_bytes(b"x")
    io.write_image_list(tmp_path / "db.txt", ["db/1.jpg", "db/2.jpg"])
    with pytest.raises(InputError, match=r"db.txt:2: image 'db/2.jpg' not found"):
        io.check_images_exist(tmp_path / "images", tmp_path / "db.txt")


def test_unreadable_image(tmp_path):
    p = tmp_path / "broken.jpg"
    p.write_bytes(b"not a jpeg")
    with pytest.raises(InputError, match="broken.jpg: image could not be decoded"):
        io.read_image(p)


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old\n")
    with pytest.raises(RuntimeError):
        with io.atomic_open(target) as f:
            f.write("half")
            raise RuntimeError("interrupted")
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


def test_a_byte_order_mark_is_not_a_field(tmp_path):
    p = tmp_path / "db_images.txt"
    p.write_bytes("\ufeffdb/0001.jpg\ndb/0002.jpg\n".encode("utf-8"))
    assert io.read_image_list(p) == ["db/0001.jpg", "db/0002.jpg"]


def test_an_empty_or_broken_image_names_the_file(tmp_path):
    from refpose.errors import InputError

    (tmp_path / "empty.jpg").write_bytes(b"")
    (tmp_path / "cut.jpg").write_bytes(b"\xff\xd8\xff\xe0 not a jpeg")
    with pytest.raises(InputError, match=r"empty.jpg: image file is empty \(0 bytes\)"):
        io.read_image(tmp_path / "empty.jpg")
    with pytest.raises(InputError, match=r"cut.jpg: image could not be decoded"):
        io.read_image(tmp_path / "cut.jpg")


def test_scene_difficulty_skips_a_pair_with_a_bad_image(tmp_path):
    import numpy as np

    from refpose.difficulty import pair_difficulty

    rng = np.random.default_rng(0)
    io.write_image(tmp_path / "day.png", (rng.random((120, 160, 3)) * 255).astype(np.uint8))
    (tmp_path / "night.png").write_bytes(b"")
    r = pair_difficulty(tmp_path, [("night.png", "day.png"), ("day.png", "day.png")])
    assert r["n_pairs"] == 1 and "night.png" in r["skipped"] and "empty" in r["skipped"]["night.png"]


def test_atomic_writes_get_the_mode_of_any_new_file(tmp_path):
    """Not mkstemp's private 0600: a dataset's files are to be shared (the umask decides, as for open())."""
    import os
    import stat

    from refpose import io

    old = os.umask(0o022)
    try:
        io.write_text(tmp_path / "a.txt", "x\n")
        (tmp_path / "b.txt").write_text("x\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == stat.S_IMODE((tmp_path / "b.txt").stat().st_mode) == 0o644


def test_atomic_dir_appears_whole_or_not_at_all(tmp_path):
    out = tmp_path / "folder"
    with io.atomic_dir(out) as tmp:
        assert tmp.parent == tmp_path and tmp.is_dir() and not out.exists()
        (tmp / "a.txt").write_text("a")
    assert (out / "a.txt").read_text() == "a"
    with pytest.raises(RuntimeError):  # an error half-way: the old folder stays, the temporary one goes
        with io.atomic_dir(out) as tmp:
            (tmp / "b.txt").write_text("b")
            raise RuntimeError("stop")
    assert sorted(p.name for p in out.iterdir()) == ["a.txt"]
    with io.atomic_dir(out) as tmp:  # a new folder replaces the old one whole
        (tmp / "c.txt").write_text("c")
    assert sorted(p.name for p in out.iterdir()) == ["c.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["folder"]
