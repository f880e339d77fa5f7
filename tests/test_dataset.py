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


def test_pair_refers_to_unknown_day_image(ds):
    with open(ds / "day_night_pairs.txt", "a") as f:
        f.write("query/night/0003.jpg extra/day/9999.jpg\n")
    with pytest.raises(InputError, match=r"day_night_pairs.txt:\d+: day image 'extra/day/9999.jpg' is not a database"):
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
