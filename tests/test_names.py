import pytest
from hypothesis import given
from hypothesis import strategies as st

from refpose.names import from_wildcard, to_wildcard

component = st.text(alphabet="abcXYZ019-._", min_size=1, max_size=8).filter(
    lambda s: "__" not in s and not s.startswith("_") and not s.endswith("_")
)


@given(st.lists(component, min_size=1, max_size=4))
def test_round_trip(parts):
    name = "/".join(parts)
    w = to_wildcard(name)
    assert "/" not in w
    assert from_wildcard(w) == name


def test_examples():
    assert to_wildcard("query/night/nexus5x/IMG_1.jpg") == "query__night__nexus5x__IMG_1.jpg"
    assert from_wildcard("db__0001.jpg") == "db/0001.jpg"


@pytest.mark.parametrize("bad", ["", "a__b.jpg", "/abs.jpg", "a//b.jpg", "a_/b.jpg", "a/_b.jpg", "a\\b.jpg"])
def test_ambiguous_names_rejected(bad):
    with pytest.raises(ValueError):
        to_wildcard(bad)


@pytest.mark.parametrize("name", ["query/{night}/1.jpg", "query/a}.jpg", "q/" + "x" * 240 + ".jpg"])
def test_names_snakemake_or_the_file_system_cannot_take_are_refused(name):
    with pytest.raises(ValueError, match="wildcard|255"):
        to_wildcard(name)
