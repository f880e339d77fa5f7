"""The `reproducible` setting (refpose.reproducible); that two reproducible runs give the same files is
tests/test_resume.py's end-to-end test."""

import pytest

from refpose.reproducible import colmap_threads, resolve


@pytest.mark.parametrize(
    "setting, synthetic, expected",
    [
        ("auto", True, True),
        ("auto", False, False),
        (True, False, True),
        (False, True, False),
        ("true", False, True),
        ("false", True, False),
    ],
)
def test_resolve(setting, synthetic, expected):
    assert resolve(setting, synthetic) is expected


def test_resolve_refuses_other_values():
    with pytest.raises(ValueError, match="reproducible"):
        resolve("yes", True)


def test_colmap_threads_is_one_in_a_reproducible_run_only():
    assert colmap_threads(8, True) == 1
    assert colmap_threads(8, False) == 8
    assert colmap_threads(1, True) == 1
