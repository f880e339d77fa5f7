"""COLMAP camera models through pycolmap: parsing, validation and (un)distortion helpers."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pycolmap


@lru_cache(maxsize=None)
def model_names() -> tuple[str, ...]:
    """Every camera model this pycolmap supports (e.g. SIMPLE_RADIAL, OPENCV, ...)."""
    names = [m for m in dir(pycolmap.CameraModelId) if m.isupper() and m != "INVALID"]
    return tuple(sorted(names))


@lru_cache(maxsize=None)
def num_params(model: str) -> int:
    cam = pycolmap.Camera.create_from_model_name(0, model, 1.0, 2, 2)
    return len(cam.params)


@lru_cache(maxsize=None)
def param_names(model: str) -> tuple[str, ...]:
    cam = pycolmap.Camera.create_from_model_name(0, model, 1.0, 2, 2)
    return tuple(p.strip() for p in cam.params_info.split(","))


def make_camera(model: str, width: int, height: int, params, camera_id: int | None = None) -> pycolmap.Camera:
    """A pycolmap camera; raises ValueError naming the problem (unknown model, wrong count...)."""
    if model not in model_names():
        raise ValueError(f"unknown camera model {model!r}; known: {', '.join(model_names())}")
    params = [float(p) for p in params]
    n = num_params(model)
    if len(params) != n:
        raise ValueError(f"camera model {model} takes {n} parameters ({', '.join(param_names(model))}), got {len(params)}")
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    if not all(np.isfinite(params)):
        raise ValueError("camera parameters must be finite numbers")
    cam = pycolmap.Camera(model=model, width=int(width), height=int(height), params=params)
    if camera_id is not None:
        cam.camera_id = camera_id
    return cam


def camera_to_line(cam: pycolmap.Camera) -> str:
    """``MODEL width height params…`` as in COLMAP's cameras.txt and Aachen's intrinsics files."""
    return " ".join([cam.model.name, str(cam.width), str(cam.height)] + [repr(float(p)) for p in cam.params])


def pinhole_K(cam: pycolmap.Camera) -> np.ndarray:
    """3x3 calibration matrix of the camera's pinhole part."""
    return np.asarray(cam.calibration_matrix(), dtype=np.float64)


def pixel_grid(width: int, height: int) -> np.ndarray:
    """(H*W, 2) centres of all pixels in COLMAP's convention (pixel (0, 0) spans [0, 1]², centre 0.5)."""
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    return np.stack([u.ravel(), v.ravel()], axis=1)


def undistortion_map(cam: pycolmap.Camera, K_pinhole: np.ndarray, rays: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """For every pixel of ``cam`` (distorted), the position in a pinhole image with ``K_pinhole``
    that shows the same ray, as maps in OpenCV's convention (integer = pixel centre):
    distorted = cv2.remap(pinhole, map_x.astype(np.float32), map_y.astype(np.float32)).
    ``rays``: the normalised coordinates of ``pixel_grid`` if already computed."""
    if rays is None:
        rays = np.asarray(cam.cam_from_img(pixel_grid(cam.width, cam.height)), dtype=np.float64)  # (x/z, y/z)
    u = K_pinhole[0, 0] * rays[:, 0] + K_pinhole[0, 2] - 0.5
    v = K_pinhole[1, 1] * rays[:, 1] + K_pinhole[1, 2] - 0.5
    shape = (cam.height, cam.width)
    return u.reshape(shape), v.reshape(shape)


def project(cam: pycolmap.Camera, X_cam: np.ndarray) -> np.ndarray:
    """Project camera-frame points (N, 3), z > 0, to pixels (N, 2) with distortion."""
    X_cam = np.asarray(X_cam, dtype=np.float64)
    return np.asarray(cam.img_from_cam(X_cam), dtype=np.float64)
