import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """The tiny synthetic preset, generated once per test session (with GT depth maps)."""
    from refpose.synthetic.scene import synthesize

    out = tmp_path_factory.mktemp("data") / "synthtown_tiny"
    synthesize(out, preset="tiny", seed=1, save_depth=True)
    return out
