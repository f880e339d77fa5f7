"""The mesh each query sees from its true pose (refpose.gt.refine.mesh_in_view), on planes whose
coverage and distances are known by construction."""

import numpy as np
import pycolmap
import pytest

from refpose.gt.refine import add_mesh_in_view, mesh_in_view
from refpose.poses import Pose
from refpose.render import RaycastRenderer

W, H, F = 64, 48, 60.0  # a pinhole camera whose principal point is the image centre: half the pixel centres have x < 0


def _camera():
    return pycolmap.Camera(model="PINHOLE", width=W, height=H, params=[F, F, W / 2, H / 2])


def _plane(x0, x1, z, y=10.0):
    """A rectangle facing the camera at z-depth ``z``, spanning x0..x1 (and |y| < 10)."""
    V = np.array([[x0, -y, z], [x1, -y, z], [x1, y, z], [x0, y, z]], float)
    return V, np.array([[0, 1, 2], [0, 2, 3]])


def _renderer(*planes):
    V, F_ = [], []
    for v, f in planes:
        F_.append(f + sum(len(x) for x in V))
        V.append(v)
    V = np.concatenate(V)
    return RaycastRenderer(V, np.concatenate(F_), np.full((len(V), 3), 0.5))


IDENTITY = Pose(np.array([1.0, 0, 0, 0]), np.zeros(3))


def test_mesh_close_on_one_half_and_far_on_the_other():
    truth = _renderer(_plane(-50, 50, 5.0))
    mesh = _renderer(_plane(-50, 0, 5.05), _plane(0, 50, 5.3))  # 5 cm off on the left, 30 cm on the right
    got = mesh_in_view(mesh, truth, _camera(), IDENTITY)
    assert got["rendered_fraction"] == got["true_surface_fraction"] == 1.0
    # the rays of this camera are at most sqrt(1 + (32/60)^2 + (24/60)^2) = 1.2 long: 5 cm along z is
    # at most 6 cm along the ray, within 10 cm; 30 cm never is
    assert got["complete_within"] == pytest.approx(0.5) and got["accurate_within"] == pytest.approx(0.5)


def test_a_hole_in_the_mesh_lowers_completeness_not_accuracy():
    truth = _renderer(_plane(-50, 50, 5.0))
    mesh = _renderer(_plane(-50, 0, 5.0))  # the right half missing
    got = mesh_in_view(mesh, truth, _camera(), IDENTITY)
    assert got["rendered_fraction"] == pytest.approx(0.5) and got["true_surface_fraction"] == 1.0
    assert got["complete_within"] == pytest.approx(0.5) and got["accurate_within"] == 1.0


def test_the_along_ray_distance_counts_not_the_depth_difference():
    # 9 cm in z: within 10 cm along the central rays, beyond it where the ray is longer than 10/9
    truth = _renderer(_plane(-50, 50, 5.0))
    mesh = _renderer(_plane(-50, 50, 5.09))
    got = mesh_in_view(mesh, truth, _camera(), IDENTITY)
    u, v = np.meshgrid(np.arange(W) + 0.5 - W / 2, np.arange(H) + 0.5 - H / 2)
    length = np.sqrt(1 + (u / F) ** 2 + (v / F) ** 2)
    assert got["complete_within"] == pytest.approx(np.mean(0.09 * length <= 0.10), abs=1e-6)
    assert 0 < got["complete_within"] < 1


def test_report_carries_the_record_fraction_and_the_medians():
    report = {"per_query": {"a": {}, "b": {}}}
    summary = {"queries": {"a": {"rendered_fraction": 0.7}, "b": {"rendered_fraction": None}}}
    view = {"rendered_fraction": 0.5, "true_surface_fraction": 1.0, "complete_within": 0.4, "accurate_within": 0.9}
    out = add_mesh_in_view(report, summary, {"a": view})
    assert out["per_query"]["a"]["rendered_fraction"] == 0.7 and out["per_query"]["a"]["mesh_at_true_pose"] == view
    assert "mesh_at_true_pose" not in out["per_query"]["b"]
    assert out["mesh_at_true_pose_complete_within_median"] == 0.4
