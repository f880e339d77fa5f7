import sys
from pathlib import Path

import numpy as np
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


@pytest.fixture(scope="session")
def small_mesh(tmp_path_factory):
    """(tests/test_refine.py, tests/test_scale.py, tests/test_invsfm.py) A textured wall (vertex colours from a real photo) 6 m in front of the origin camera."""
    import open3d as o3d
    from skimage import data as skdata

    tex = skdata.astronaut()
    n = 200
    u, v = np.meshgrid(np.linspace(-4, 4, n), np.linspace(-3, 3, n))
    V = np.stack([u.ravel(), v.ravel(), np.full(u.size, 6.0)], 1)
    idx = np.arange(n * n).reshape(n, n)
    F = np.concatenate(
        [
            np.stack([idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:]], -1).reshape(-1, 3),
            np.stack([idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 3),
        ]
    )
    rows, cols = np.meshgrid(np.linspace(0, 511, n).astype(int), np.linspace(0, 511, n).astype(int), indexing="ij")
    C = tex[rows.ravel(), cols.ravel()] / 255.0  # vertex (i, j) takes texel (i, j) of the photo
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(F))
    m.vertex_colors = o3d.utility.Vector3dVector(C)
    path = tmp_path_factory.mktemp("mesh") / "wall.ply"
    o3d.io.write_triangle_mesh(str(path), m)
    return path
