"""Camera models via pycolmap: distortion round trips, undistortion maps against projection."""

import numpy as np
import pytest

from refpose.cameras import make_camera, project, undistortion_map


@pytest.mark.parametrize("params", [[800, 512, 384, -0.03], [700, 500, 380, 0.02]])
def test_simple_radial_round_trip(params):
    cam = make_camera("SIMPLE_RADIAL", 1024, 768, params)
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [1024, 768], (500, 2))
    rays = np.asarray(cam.cam_from_img(uv))
    X = np.c_[rays, np.ones(len(rays))] * rng.uniform(1, 50, (len(rays), 1))
    np.testing.assert_allclose(project(cam, X), uv, atol=1e-6)
    # independent: SIMPLE_RADIAL's formula, u = f * x * (1 + k r^2) + cx
    f, cx, cy, k = params
    r2 = np.sum(rays**2, 1)
    np.testing.assert_allclose(f * rays[:, 0] * (1 + k * r2) + cx, uv[:, 0], atol=1e-6)


def test_undistortion_map_matches_projection():
    cam = make_camera("SIMPLE_RADIAL", 320, 240, [250, 160, 120, -0.04])
    K = np.array([[250, 0, 170], [0, 250, 130], [0, 0, 1.0]])
    mx, my = undistortion_map(cam, K)
    # the pinhole pixel of distorted pixel (u, v) shows the ray that the distorted camera assigns to it
    for u, v in [(0, 0), (319, 239), (160, 120), (10, 200)]:
        x = (mx[v, u] + 0.5 - K[0, 2]) / K[0, 0]
        y = (my[v, u] + 0.5 - K[1, 2]) / K[1, 1]
        np.testing.assert_allclose(project(cam, [[x, y, 1.0]])[0], [u + 0.5, v + 0.5], atol=1e-6)
