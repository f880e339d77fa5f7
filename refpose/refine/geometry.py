"""The refinement's geometry: effective inliers, lifting rendered keypoints to 3D through the rendered
depth, the pose from 2D-3D correspondences and its reprojection errors."""

from __future__ import annotations

import copy

import numpy as np

from ..cameras import COLMAP_FROM_OPENCV, backproject, project, sample_inverse_depth
from ..poses import Pose
from .conf import RefineConf


def effective_inliers(uv: np.ndarray, cell_px: float = 50) -> int:
    """Number of distinct ``cell_px``-sized grid cells that hold at least one of the points ``uv``."""
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    if len(uv) == 0:
        return 0
    return len(np.unique(np.floor(uv / cell_px).astype(np.int64), axis=0))


def lift(keypoints: np.ndarray, depth: np.ndarray, camera, pose: Pose, max_depth_jump: float = 0.03):
    """3D world points of rendered keypoints (OpenCV pixel convention) through the rendered z-depth,
    interpolated bilinearly in inverse depth (exact on planes). Points whose 2×2 depth block has an
    invalid pixel or varies by more than ``max_depth_jump`` (relative) are not lifted.
    Returns (X (N, 3), ok (N,) bool)."""
    kp = np.asarray(keypoints, np.float64).reshape(-1, 2)
    z, block, inside = sample_inverse_depth(depth, kp)
    with np.errstate(invalid="ignore"):
        ok = inside & np.isfinite(z) & (block.max(0) <= block.min(0) * (1 + max_depth_jump))
    X = pose.to_world(backproject(camera, kp + COLMAP_FROM_OPENCV, z))
    return X, ok


def solve_pose(points2D, points3D, camera, conf: RefineConf):
    """LO-RANSAC P3P + non-linear refinement (pycolmap); None when no pose is found."""
    import pycolmap

    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = conf.ransac_max_error_px
    est.ransac.random_seed = 0
    ref = pycolmap.AbsolutePoseRefinementOptions()
    ref.refine_focal_length = conf.refine_focal_length
    ref.refine_extra_params = conf.refine_extra_params
    cam = copy.deepcopy(camera)  # refinement of intrinsics must not change the caller's camera
    ans = pycolmap.estimate_and_refine_absolute_pose(
        np.asarray(points2D, np.float64), np.asarray(points3D, np.float64), cam, est, ref
    )
    if ans is None:
        return None
    return Pose.from_rigid3d(ans["cam_from_world"]), np.asarray(ans["inlier_mask"], bool), cam


def reprojection_errors(points2D, points3D, camera, pose: Pose) -> np.ndarray:
    X = pose.transform(points3D)
    err = np.full(len(X), np.inf)
    front = X[:, 2] > 1e-6
    if front.any():
        err[front] = np.linalg.norm(project(camera, X[front]) - points2D[front], axis=1)
    return err
