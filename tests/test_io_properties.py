"""Property-based tests of the list readers (refpose.io): any line either parses to finite, valid values
or raises InputError with ``file:line``, never another exception."""

import math
import re
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from refpose import io
from refpose.errors import InputError

SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])

names = st.one_of(
    st.sampled_from(["db/0001.jpg", "query/night/0001.jpg", "a.jpg", "../x.jpg", "/etc/passwd", "a\\b.jpg", "x/../../y"]),
    st.text(
        st.characters(blacklist_categories=("Cc", "Cs", "Zs", "Zl", "Zp"), blacklist_characters="#"), min_size=1, max_size=12
    ),
)
numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**6), 10**6).map(str),
    st.sampled_from(["nan", "inf", "-inf", "1e400", "0x10", "1,5", "", "--1", "1e", "½", "٣", "NaN", "0.0"]),
)
models = st.sampled_from(["SIMPLE_RADIAL", "PINHOLE", "OPENCV", "SIMPLE_PINHOLE", "RADIAL", "simple_radial", "FOO", "1"])
sep = st.sampled_from([" ", "  ", "\t", " \t "])


def line_of(*parts):
    """A line of the given field strategies, plus sometimes extra or missing fields and a comment."""
    return st.tuples(st.tuples(*parts), st.lists(numbers, max_size=2), st.integers(0, len(parts)), sep, st.booleans()).map(
        lambda t: t[3].join([*t[0][: len(t[0]) - (t[2] if t[2] < 2 else 0)], *t[1]]) + (" # note" if t[4] else "")
    )


def lines(line):
    return st.lists(st.one_of(line, st.sampled_from(["", "# comment", "   "])), min_size=1, max_size=6)


def _read(reader, text_lines, bom=False):
    """(result or None, error or None, number of lines) of ``reader`` on a file of ``text_lines``."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "list.txt"
        p.write_text(("\ufeff" if bom else "") + "\n".join(text_lines) + "\n", encoding="utf-8")
        try:
            return reader(p), None, p
        except InputError as e:
            return None, e, p


def _check_error(e, p, n_lines):
    assert e.path == str(p)
    assert isinstance(e.line, int) and 1 <= e.line <= n_lines, (str(e), e.line)
    assert str(e).startswith(f"{p}:{e.line}: ") and e.problem


def _check_name(name):
    assert name and not re.search(r"\s", name) and "#" not in name
    assert not name.startswith("/") and "\\" not in name and ".." not in Path(name).parts


@SETTINGS
@given(lines(line_of(names, numbers, numbers, numbers, numbers, numbers, numbers, numbers)), st.booleans())
def test_read_poses(text_lines, bom):
    res, err, p = _read(io.read_poses, text_lines, bom)
    if err:
        return _check_error(err, p, len(text_lines))
    for name, pose in res.items():
        _check_name(name)
        assert np.all(np.isfinite(pose.q)) and np.all(np.isfinite(pose.t))
        assert abs(np.linalg.norm(pose.q) - 1) < 2e-3


@SETTINGS
@given(lines(line_of(names, models, numbers, numbers, numbers, numbers, numbers, numbers)), st.booleans())
def test_read_camera_records_and_cameras(text_lines, bom):
    res, err, p = _read(io.read_camera_records, text_lines, bom)
    if err:
        return _check_error(err, p, len(text_lines))
    for name, rec in res.items():
        _check_name(name)
        assert isinstance(rec["width"], int) and isinstance(rec["height"], int)
        assert rec["params"] and all(math.isfinite(v) for v in rec["params"])
    cams, err, p = _read(io.read_cameras, text_lines, bom)  # the pycolmap cameras: valid per camera model
    if err:
        return _check_error(err, p, len(text_lines))
    for cam in cams.values():
        assert cam.width > 0 and cam.height > 0 and np.all(np.isfinite(cam.params))
        assert all(cam.params[i] > 0 for i in cam.focal_length_idxs())


@SETTINGS
@given(lines(line_of(names, names)), st.booleans())
def test_read_pairs(text_lines, bom):
    res, err, p = _read(io.read_pairs, text_lines, bom)
    if err:
        return _check_error(err, p, len(text_lines))
    for a, b in res:
        _check_name(a)
        _check_name(b)
    assert len({a for a, _ in res}) == len(res)


@SETTINGS
@given(lines(line_of(names)), st.booleans())
def test_read_image_list(text_lines, bom):
    res, err, p = _read(io.read_image_list, text_lines, bom)
    if err:
        return _check_error(err, p, len(text_lines))
    for name in res:
        _check_name(name)
    assert len(set(res)) == len(res)


@SETTINGS
@given(lines(line_of(names, numbers, numbers, numbers)), st.booleans())
def test_read_scale_reference(text_lines, bom):
    res, err, p = _read(io.read_scale_reference, text_lines, bom)
    if err:
        return _check_error(err, p, len(text_lines))
    for name, c in res.items():
        _check_name(name)
        assert c.shape == (3,) and np.all(np.isfinite(c))


@SETTINGS
@given(st.binary(max_size=200))
def test_any_bytes_give_an_input_error_or_a_list(data):
    """A binary file: decoded as UTF-8 or an InputError naming the file (no line: it is not text)."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "list.txt"
        p.write_bytes(data)
        for reader in (io.read_poses, io.read_camera_records, io.read_pairs, io.read_image_list, io.read_scale_reference):
            try:
                reader(p)
            except InputError as e:
                assert e.path == str(p) and str(e).startswith(f"{p}:")
