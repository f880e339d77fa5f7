"""Which cameras see a surface point: the one test behind the synthetic generator's coverage guarantee
(:meth:`refpose.synthetic.shots.Planner.covered`: a query must show what two day images see) and the
ground-truth evaluation's completeness (:func:`refpose.gt.mesh.seen_by`: what two database images see),
so that the coverage the generator guarantees is the coverage the evaluation measures.

A camera sees a point when

* the point is in front, at a z-depth above ``min_depth``, and projects into the camera's image
  (pycolmap's ``img_from_cam``, distortion included, COLMAP pixels in [0, width) × [0, height)): the one
  field-of-view test. A caller that wants a narrower view (the generator asks for coverage away from the
  image borders) passes cameras of that view, e.g. :func:`window_camera`;
* it is nearer than ``max_dist`` to the camera centre and the viewing ray is less than
  ``max_incidence_deg`` off the surface normal (either side);
* a ray cast from the camera centre towards it (Open3D ``RaycastingScene``) hits nothing more than
  :data:`OCCLUSION_EPS` before it: the one occlusion test.
"""

from __future__ import annotations

import numpy as np

from .cameras import make_camera
from .poses import to_camera

# metres: a point counts as unoccluded when the first surface on the ray from the camera lies no more
# than this before it. It absorbs the float32 ray casting error at the point's own surface (well under
# a millimetre at 30 m) and lets points within 2 cm of a concave edge (a wall's foot) count as seen.
# The evaluation's value; the generator's coverage test used 0.05 before it shared this one, and accepts
# the same shots with 0.02 (tiny seeds 0-8, default seeds 0-3 compared). With 0.05 the evaluation
# would count 1.2 % more true samples as seen on the tiny preset.
OCCLUSION_EPS = 0.02


def window_camera(half_width: float, half_height: float, scale: float = 100.0):
    """A pinhole camera whose image is the window |x/z| < half_width, |y/z| < half_height of normalised
    image coordinates, centred on the optical axis (to the precision of its ``scale`` px per unit)."""
    w, h = round(2 * half_width * scale), round(2 * half_height * scale)
    return make_camera("PINHOLE", w, h, [scale, scale, w / 2, h / 2])


def views_seeing(
    points: np.ndarray,
    normals: np.ndarray,
    cameras: list,
    scene,
    min_depth: float = 0.1,
    max_dist: float = np.inf,
    max_incidence_deg: float = 90.0,
) -> np.ndarray:
    """For each of ``points`` (N, 3; world frame, on the surface with unit ``normals``), the number of
    ``cameras`` ((pycolmap.Camera, Pose) pairs) that see it unoccluded (the module's tests) against the
    surface in ``scene`` (an Open3D ``RaycastingScene``). Returns (N,) int."""
    import open3d as o3d

    points = np.asarray(points, np.float64)
    count = np.zeros(len(points), int)
    cos_max = np.cos(np.radians(max_incidence_deg))
    for cam, pose in cameras:
        Xc = to_camera(points, pose.R, pose.t)
        front = Xc[:, 2] > min_depth
        uv = np.full((len(points), 2), -1.0)
        uv[front] = np.asarray(cam.img_from_cam(Xc[front]))
        inside = front & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] < cam.height)
        c = pose.center
        d = points - c
        dist = np.linalg.norm(d, axis=1)
        ray = d / np.maximum(dist, 1e-9)[:, None]
        ok = inside & (dist < max_dist) & (np.abs(np.sum(ray * normals, axis=1)) > cos_max)
        if not ok.any():
            continue
        rays = np.concatenate([np.broadcast_to(c, (ok.sum(), 3)), ray[ok]], 1).astype(np.float32)
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        vis = np.zeros(len(points), bool)
        vis[ok] = t > dist[ok] - OCCLUSION_EPS
        count += vis
    return count
