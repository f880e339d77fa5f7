"""The input layout check: every bad input is a clear error naming file, line and what is wrong."""

import shutil

import pytest

from refpose.dataset import load_dataset
from refpose.errors import InputError


@pytest.fixture
def ds(tiny_dataset, tmp_path):
    """A private copy of the tiny dataset to break."""
    dst = tmp_path / "ds"
    shutil.copytree(tiny_dataset, dst, ignore=shutil.ignore_patterns("depth"))
    return dst


def test_valid(ds):
    assert load_dataset(ds).summary()["queries"] == 3


def test_missing_listed_image(ds):
    (ds / "images" / "db" / "0003.jpg").unlink()
    with pytest.raises(InputError, match=r"db_images.txt:\d+: image 'db/0003.jpg' not found"):
        load_dataset(ds)


def test_malformed_query_line(ds):
    p = ds / "queries_with_intrinsics.txt"
    lines = p.read_text().splitlines()
    i = next(k for k, line in enumerate(lines) if line and not line.startswith("#"))
    lines[i] = lines[i].replace("SIMPLE_RADIAL", "SIMPLE_RADIALL")
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=rf"queries_with_intrinsics.txt:{i + 1}: .*unknown camera model 'SIMPLE_RADIALL'"):
        load_dataset(ds)


def test_pair_refers_to_missing_day_image(ds):
    # a day photo need not be in the model's lists (it is then localized on its own), but it must exist
    with open(ds / "day_night_pairs.txt", "a") as f:
        f.write("query/night/0003.jpg extra/day/9999.jpg\n")
    with pytest.raises(InputError, match=r"day_night_pairs.txt:\d+: image 'extra/day/9999.jpg' not found"):
        load_dataset(ds)


def test_pair_whose_day_image_is_a_query(ds):
    with open(ds / "day_night_pairs.txt", "a") as f:
        f.write("query/night/0003.jpg query/night/0001.jpg\n")
    with pytest.raises(InputError, match=r"day_night_pairs.txt:\d+: day image 'query/night/0001.jpg' is a night query"):
        load_dataset(ds)


def test_empty_database_list_is_an_error(ds):
    # pycolmap reads an empty name list as "every image in the folder": the queries would enter the model
    (ds / "db_images.txt").write_text("# nothing here\n\n")
    with pytest.raises(InputError, match=r"db_images.txt: lists no image"):
        load_dataset(ds)


def test_initial_pose_for_unknown_query(ds):
    with open(ds / "initial_poses.txt", "a") as f:
        f.write("query/night/9999.jpg 1 0 0 0 0 0 0\n")
    with pytest.raises(InputError, match=r"initial_poses.txt:\d+: initial pose for 'query/night/9999.jpg'"):
        load_dataset(ds)


def test_duplicate_database_image(ds):
    with open(ds / "db_images.txt", "a") as f:
        f.write("db/0001.jpg\n")
    with pytest.raises(InputError, match=r"db_images.txt:\d+: duplicate image name 'db/0001.jpg'"):
        load_dataset(ds)


def test_missing_required_files(ds):
    (ds / "queries_with_intrinsics.txt").unlink()
    with pytest.raises(InputError, match="required file queries_with_intrinsics.txt is missing"):
        load_dataset(ds)
    shutil.rmtree(ds / "images")
    with pytest.raises(InputError, match="required folder images/ is missing"):
        load_dataset(ds)


def test_plan_reads_each_query_s_own_lines(ds):
    """What the DAG is built from (refpose.plan): every query with its camera line, given pose and day
    photo, read without pycolmap; a day photo outside the model's lists is localized on its own."""
    import subprocess
    import sys

    from refpose import io
    from refpose.plan import plan_dataset

    p = plan_dataset(ds)
    cams = io.read_cameras(ds / "queries_with_intrinsics.txt")
    assert list(p.queries) == list(cams)
    for name, q in p.queries.items():
        assert q.camera["model"] == cams[name].model.name and q.camera["params"] == list(cams[name].params)
    pairs = dict(io.read_pairs(ds / "day_night_pairs.txt"))
    given = io.read_poses(ds / "initial_poses.txt")
    assert {n: q.day for n, q in p.queries.items() if q.day} == pairs
    assert {n for n, q in p.queries.items() if q.given} == set(given)
    assert p.localized_day_photos() == []  # the tiny preset's day photos are all in extra_day_images.txt
    day = sorted(pairs.values())[0]
    extra = ds / "extra_day_images.txt"
    extra.write_text("".join(line for line in extra.read_text().splitlines(True) if not line.startswith(day)))
    assert plan_dataset(ds).localized_day_photos() == [day]
    code = f"import sys; from refpose.plan import plan_dataset; plan_dataset({str(ds)!r}); print('pycolmap' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_plan_refuses_a_query_name_that_cannot_be_a_wildcard(ds):
    from refpose.plan import plan_dataset

    q = ds / "queries_with_intrinsics.txt"
    n = sum(1 for line in q.read_text().splitlines() if line.strip())
    with open(q, "a") as f:
        f.write("query/night/a__b.jpg SIMPLE_RADIAL 800 600 700 400 300 0\n")
    with pytest.raises(
        InputError, match=rf"queries_with_intrinsics.txt:{n + 1}: image name 'query/night/a__b.jpg' contains '__'"
    ):
        plan_dataset(ds)


def _replace_first_record(path, edit):
    """Apply ``edit`` to the fields of the first record of ``path``; return its line number."""
    lines = path.read_text().splitlines()
    i = next(k for k, line in enumerate(lines) if line.strip() and not line.startswith("#"))
    lines[i] = " ".join(edit(lines[i].split()))
    path.write_text("\n".join(lines) + "\n")
    return i + 1


def test_query_with_zero_focal_length(ds):
    # a focal length of 0 passed the form checks and failed every step of that query with a NaN error
    p = ds / "queries_with_intrinsics.txt"
    n = _replace_first_record(p, lambda f: f[:4] + ["0"] + f[5:])
    name = next(line.split()[0] for line in p.read_text().splitlines()[n - 1 :])
    with pytest.raises(
        InputError, match=rf"queries_with_intrinsics.txt:{n}: image '{name}': focal length must be > 0, got f = 0"
    ):
        load_dataset(ds)


def test_query_with_principal_point_far_outside(ds):
    p = ds / "queries_with_intrinsics.txt"
    n = _replace_first_record(p, lambda f: f[:5] + [str(10 * int(f[2]))] + f[6:])
    with pytest.raises(InputError, match=rf"queries_with_intrinsics.txt:{n}: image '.*': principal point cx = .* outside"):
        load_dataset(ds)


def test_truncated_database_image_is_named(ds):
    """A database JPEG cut in half decodes in OpenCV (grey below the cut) and passes PIL's verify(): the
    check decodes it and names it with its list's line."""
    import cv2

    p = ds / "images" / "db" / "0002.jpg"
    data = p.read_bytes()
    assert cv2.imread(str(p)) is not None
    p.write_bytes(data[: len(data) // 2])
    assert cv2.imread(str(p)) is not None  # why OpenCV is not the check
    n = next(k for k, line in enumerate((ds / "db_images.txt").read_text().splitlines(), 1) if line == "db/0002.jpg")
    with pytest.raises(InputError, match=rf"db_images.txt:{n}: image 'db/0002.jpg': image is truncated or corrupt"):
        load_dataset(ds)
    p.write_bytes(b"")
    with pytest.raises(InputError, match=rf"db_images.txt:{n}: image 'db/0002.jpg': image file is empty"):
        load_dataset(ds)
    p.write_bytes(b"GIF89a not really")
    with pytest.raises(InputError, match=rf"db_images.txt:{n}: image 'db/0002.jpg': not an image file"):
        load_dataset(ds)


def test_truncated_query_image_is_no_dataset_error(ds):
    # a bad query image fails its own query only (refine_query records it)
    p = next((ds / "images" / "query").rglob("*.jpg"))
    p.write_bytes(p.read_bytes()[:1000])
    load_dataset(ds)


def test_database_image_whose_size_differs_from_its_intrinsics_line(ds):
    import cv2

    from refpose import io

    cams = io.read_camera_records(ds / "db_intrinsics.txt")
    name = next(iter(cams))
    w, h = cams[name]["width"], cams[name]["height"]
    img = io.read_image(ds / "images" / name)
    io.write_image(ds / "images" / name, cv2.resize(img, (w // 2, h // 2)))
    with pytest.raises(
        InputError,
        match=rf"db_intrinsics.txt:{cams[name]['line']}: image '{name}' is {w // 2}x{h // 2} but its line says {w}x{h}",
    ):
        load_dataset(ds)


def test_model_image_check_is_fast(ds):
    import time

    from refpose.dataset import check_model_images

    d = load_dataset(ds, check_images=False)
    t = time.perf_counter()
    sizes = check_model_images(d)
    per_image = (time.perf_counter() - t) / len(sizes)
    assert len(sizes) >= len(d.db) and per_image < 0.02, per_image  # the default dataset: ~120 images in ~0.5 s


def test_image_symlink_out_of_the_dataset_is_refused(ds, tmp_path):
    """A listed image that is a symbolic link resolving outside data/<ds>/ is refused when the DAG is
    built (refpose.plan), unless the dataset's allow_symlinks; links inside the folder are fine."""
    import os

    from refpose.plan import plan_dataset

    img = ds / "images" / "db" / "0001.jpg"
    n = next(k for k, line in enumerate((ds / "db_images.txt").read_text().splitlines(), 1) if line == "db/0001.jpg")
    img.unlink()
    img.symlink_to("/etc/passwd")
    msg = (
        rf"db_images.txt:{n}: images/db/0001.jpg is a symbolic link to /etc/passwd, outside {ds}/ "
        rf"\(set datasets.ds.allow_symlinks: true to allow it\)"
    )
    with pytest.raises(InputError, match=msg):
        plan_dataset(ds)
    with pytest.raises(InputError, match=msg):
        load_dataset(ds)
    plan_dataset(ds, allow_symlinks=True)  # then allowed (the image check then finds it is no image)
    # a link that stays inside the dataset folder is fine
    img.unlink()
    img.symlink_to(os.path.relpath(ds / "images" / "db" / "0002.jpg", img.parent))
    plan_dataset(ds)
    # a linked folder counts too: images/query -> somewhere else
    outside = tmp_path / "elsewhere"
    (ds / "images" / "query").rename(outside)
    (ds / "images" / "query").symlink_to(outside)
    with pytest.raises(
        InputError, match=rf"queries_with_intrinsics.txt:\d+: images/query is a symbolic link to {outside}, outside"
    ):
        plan_dataset(ds)
    # the whole dataset folder may be a link
    plan_dataset(ds, allow_symlinks=True)
    linked = tmp_path / "linked_ds"
    (ds / "images" / "query").unlink()
    outside.rename(ds / "images" / "query")
    linked.symlink_to(ds)
    plan_dataset(linked)
