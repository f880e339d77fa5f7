"""COLMAP camera models through pycolmap: parsing, validation and (un)distortion helpers; the
geometry of a camera's image: pixel conventions, projection and back-projection, pixel rays and the
sampling of depth maps. The world ↔ camera transforms are in :mod:`refpose.poses`.

Pixel conventions. COLMAP (and pycolmap's ``img_from_cam`` / ``cam_from_img``): pixel (i, j) spans
[i, i + 1) × [j, j + 1), its centre is at (i + 0.5, j + 0.5). OpenCV (``cv2.remap``, keypoint
detectors, array indices): the centre of pixel (i, j) is at (i, j). A COLMAP position is the OpenCV
one plus :data:`COLMAP_FROM_OPENCV`. Functions below say which convention they take."""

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


@lru_cache(maxsize=None)
def param_roles(model: str) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(indices of the focal length(s), indices of the principal point) in the model's parameters, as
    pycolmap's camera models define them."""
    cam = pycolmap.Camera.create_from_model_name(0, model, 1.0, 2, 2)
    return tuple(cam.focal_length_idxs()), tuple(cam.principal_point_idxs())


# how far outside the image a principal point may lie, in image widths / heights: [-m w, (1 + m) w] × [-m h, (1 + m) h]
PRINCIPAL_POINT_MARGIN = 0.5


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
    f_idx, pp_idx = param_roles(model)
    names = param_names(model)
    for i in f_idx:
        if params[i] <= 0:
            raise ValueError(f"focal length must be > 0, got {names[i]} = {params[i]:g} (camera model {model})")
    m = PRINCIPAL_POINT_MARGIN
    for i, size, axis in zip(pp_idx, (width, height), ("width", "height")):
        if not -m * size <= params[i] <= (1 + m) * size:
            raise ValueError(
                f"principal point {names[i]} = {params[i]:g} is far outside the image: it must lie within "
                f"[{-m:g}, {1 + m:g}] × the image {axis} ({-m * size:g} .. {(1 + m) * size:g} px; image {width}x{height})"
            )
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


COLMAP_FROM_OPENCV = 0.5  # add to an OpenCV (array-index) pixel position to get COLMAP's


def homogeneous(xy: np.ndarray) -> np.ndarray:
    """(..., 2) normalised image coordinates (x/z, y/z) -> (..., 3) rays (x/z, y/z, 1), with unit z."""
    xy = np.asarray(xy, dtype=np.float64)
    return np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)


def pixel_rays(cam: pycolmap.Camera, uv: np.ndarray) -> np.ndarray:
    """Camera-frame rays (N, 3), unit z (so a ray times a z-depth is the point), through the COLMAP
    pixel positions ``uv`` (N, 2) of ``cam``, distortion included."""
    return homogeneous(cam.cam_from_img(np.asarray(uv, dtype=np.float64)))


def pinhole_rays(K: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Camera-frame rays (..., 3), unit z, through the COLMAP pixel positions ``uv`` (..., 2) of a pinhole
    camera with calibration matrix ``K`` (no skew)."""
    uv = np.asarray(uv, dtype=np.float64)
    return homogeneous((uv - K[:2, 2]) / np.diag(K)[:2])


def backproject(cam: pycolmap.Camera, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Camera-frame points (N, 3) at z-depths ``z`` (N,) on the rays of the COLMAP pixel positions ``uv``."""
    return pixel_rays(cam, uv) * np.asarray(z, dtype=np.float64)[:, None]


def pixel_grid(width: int, height: int) -> np.ndarray:
    """(H*W, 2) centres of all pixels in COLMAP's convention (pixel (0, 0) spans [0, 1]², centre 0.5)."""
    u, v = np.meshgrid(np.arange(width) + COLMAP_FROM_OPENCV, np.arange(height) + COLMAP_FROM_OPENCV)
    return np.stack([u.ravel(), v.ravel()], axis=1)


def undistortion_map(
    cam: pycolmap.Camera, K_pinhole: np.ndarray, rays: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """For every pixel of ``cam`` (distorted), the position in a pinhole image with ``K_pinhole``
    that shows the same ray, as maps in OpenCV's convention (integer = pixel centre):
    distorted = cv2.remap(pinhole, map_x.astype(np.float32), map_y.astype(np.float32)).
    ``rays``: the normalised coordinates of ``pixel_grid`` if already computed."""
    if rays is None:
        rays = np.asarray(cam.cam_from_img(pixel_grid(cam.width, cam.height)), dtype=np.float64)  # (x/z, y/z)
    u = K_pinhole[0, 0] * rays[:, 0] + K_pinhole[0, 2] - COLMAP_FROM_OPENCV
    v = K_pinhole[1, 1] * rays[:, 1] + K_pinhole[1, 2] - COLMAP_FROM_OPENCV
    shape = (cam.height, cam.width)
    return u.reshape(shape), v.reshape(shape)


def project(cam: pycolmap.Camera, X_cam: np.ndarray) -> np.ndarray:
    """Project camera-frame points (N, 3), z > 0, to COLMAP pixel positions (N, 2) with distortion."""
    X_cam = np.asarray(X_cam, dtype=np.float64)
    return np.asarray(cam.img_from_cam(X_cam), dtype=np.float64)


# the camera models :func:`project_inplace` projects in numpy; the others go through pycolmap
NUMPY_PROJECTION_MODELS = frozenset({"SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV"})
# pycolmap's img_from_cam gives no pixel (NaN) for a point with z below this (DBL_EPSILON)
MIN_PROJECTION_Z = float(np.finfo(np.float64).eps)
PROJECTION_SCRATCH_ROWS = 6  # the rows of scratch :func:`project_inplace` uses (OPENCV)


def project_inplace(model: str, params, x: np.ndarray, y: np.ndarray, z: np.ndarray, tmp: np.ndarray | None = None) -> None:
    """:func:`project` in numpy for a model of :data:`NUMPY_PROJECTION_MODELS`, on camera-frame
    coordinates given as three float64 arrays (M,): the COLMAP pixel positions overwrite ``x`` (u) and
    ``y`` (v); ``z`` is kept. ``params``: the camera's, or one row (M,) per parameter (each point with its
    own camera). ``tmp``: scratch of at least (:data:`PROJECTION_SCRATCH_ROWS`, M) float64
    (allocated if None). COLMAP's formulas in its order of operations (sensor/models.h), so the pixels
    equal pycolmap's (tests/test_cameras.py); where pycolmap has no pixel (z < :data:`MIN_PROJECTION_Z`,
    or NaN) the result is NaN, as pycolmap's. For many points with one camera this is several times
    faster than a pycolmap call plus its temporaries, chiefly by writing into reused buffers."""
    if model not in NUMPY_PROJECTION_MODELS:
        raise ValueError(f"camera model {model} is not projected in numpy ({', '.join(sorted(NUMPY_PROJECTION_MODELS))} are)")
    if tmp is None:
        tmp = np.empty((PROJECTION_SCRATCH_ROWS, len(x)))
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        _project_inplace(model, list(params), x, y, z, tmp)
        behind = ~(z >= MIN_PROJECTION_Z)
    if behind.any():
        x[behind] = np.nan
        y[behind] = np.nan


def _project_inplace(model, p, x, y, z, tmp):
    m = len(x)
    if model in ("SIMPLE_PINHOLE", "PINHOLE"):  # COLMAP: x = f u / w + c
        fx, fy, cx, cy = (p[0], p[0], p[1], p[2]) if model == "SIMPLE_PINHOLE" else p[:4]
        x *= fx
        x /= z
        x += cx
        y *= fy
        y /= z
        y += cy
        return
    np.divide(x, z, out=x)  # the normalised image plane: u = x / z, v = y / z
    np.divide(y, z, out=y)
    u2, v2, r2, radial, a, b = (tmp[k, :m] for k in range(PROJECTION_SCRATCH_ROWS))
    np.multiply(x, x, out=u2)
    np.multiply(y, y, out=v2)
    np.add(u2, v2, out=r2)
    if model == "SIMPLE_RADIAL":  # radial = k r2
        np.multiply(r2, p[3], out=radial)
    else:  # radial = k1 r2 + k2 r2 r2
        k1, k2 = (p[3], p[4]) if model == "RADIAL" else (p[4], p[5])
        np.multiply(r2, k2, out=a)
        a *= r2
        np.multiply(r2, k1, out=radial)
        radial += a
    if model == "OPENCV":
        # du = u radial + 2 p1 uv + p2 (r2 + 2 u2), dv = v radial + 2 p2 uv + p1 (r2 + 2 v2)
        p1, p2 = p[6], p[7]
        uv = radial  # its row is free once u radial and v radial are taken
        np.multiply(x, radial, out=a)  # u radial
        np.multiply(y, radial, out=b)  # v radial
        np.multiply(x, y, out=uv)
        u2 *= 2.0
        u2 += r2
        u2 *= p2
        v2 *= 2.0
        v2 += r2
        v2 *= p1
        np.multiply(uv, 2.0 * p1, out=r2)
        a += r2
        a += u2
        np.multiply(uv, 2.0 * p2, out=r2)
        b += r2
        b += v2
    else:  # du = u radial, dv = v radial
        np.multiply(x, radial, out=a)
        np.multiply(y, radial, out=b)
    x += a
    y += b
    fx, fy, cx, cy = p[:4] if model == "OPENCV" else (p[0], p[0], p[1], p[2])
    x *= fx
    x += cx
    y *= fy
    y += cy


def sample_inverse_depth(depth: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The z-depth map ``depth`` (H×W; NaN or ≤ 0 where there is no surface) at sub-pixel positions ``xy``
    (N, 2) in OpenCV's convention (pixel centres at integers): the bilinear interpolation of the inverse
    depth of the 2×2 block of pixel centres around each position. Inverse depth is affine in the image
    of a plane, so this is exact on planes (interpolating depth itself is not). A position beyond the
    outermost pixel centres takes the border block, clamped to its edge.

    Returns (z (N,) float64, NaN unless all four pixels of the block have a depth and the position is
    finite; the block's depths (4, N) float64, top-left, top-right, bottom-left, bottom-right, for
    the caller's own test of a depth edge; inside (N,) bool: the block needs no clamping, i.e. the
    position lies between the centres of the map's border pixels, the last ones excluded)."""
    return InverseDepthSampler(depth.shape, xy)(depth)


_CHUNK = 1 << 14  # positions at a time: arrays that stay in the cache, about 2× faster on a whole image


class InverseDepthSampler:
    """:func:`sample_inverse_depth` at fixed positions ``xy`` on depth maps of one ``shape``: each
    position's block and bilinear weights are found once, so that a renderer, which samples every
    rendering of a camera at the same positions, only gathers and weighs (the same values, bit for bit).
    Holds about 40 bytes a position."""

    def __init__(self, shape: tuple[int, int], xy: np.ndarray):
        H, W = shape
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        self.shape, self.n, self.parts = (H, W), len(xy), []
        for s in range(0, len(xy), _CHUNK):
            x, y = xy[s : s + _CHUNK, 0], xy[s : s + _CHUNK, 1]
            finite = np.isfinite(x) & np.isfinite(y)
            if not finite.all():
                x, y = np.where(finite, x, 0.0), np.where(finite, y, 0.0)
            x0, y0 = np.floor(x), np.floor(y)
            inside = finite & (x0 >= 0) & (y0 >= 0) & (x0 < W - 1) & (y0 < H - 1)
            np.clip(x0, 0, W - 2, out=x0)
            np.clip(y0, 0, H - 2, out=y0)
            fx, fy = np.clip(x - x0, 0, 1), np.clip(y - y0, 0, 1)
            gx, gy = 1 - fx, 1 - fy
            i = (y0 * W + x0).astype(np.intp)  # flat index of the block's top-left pixel
            weights = np.stack([gx * gy, fx * gy, gx * fy, fx * fy])  # of the block's four pixels
            self.parts.append((slice(s, s + _CHUNK), i, weights, None if finite.all() else finite, inside))

    def __call__(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(z, block, inside) of ``depth`` as :func:`sample_inverse_depth` gives them."""
        return self._sample(depth, inverse=False)

    def inverse(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(z, the inverse depths of each position's block (4, N), NaN for a pixel without depth, inside):
        for a caller that tests the block in inverse depth (a renderer's planarity test), without dividing
        again."""
        return self._sample(depth, inverse=True)

    def _sample(self, depth: np.ndarray, inverse: bool):
        if depth.shape != self.shape:
            raise ValueError(f"a depth map of shape {depth.shape}; this sampler is for {self.shape}")
        flat, W = depth.ravel(), self.shape[1]
        with np.errstate(divide="ignore", invalid="ignore"):  # each pixel's inverse depth, once
            inv = np.where(flat > 0, 1.0 / flat.astype(np.float64), np.nan)
        z, block, inside = np.empty(self.n), np.empty((4, self.n)), np.empty(self.n, bool)
        for c, i, w, finite, ins in self.parts:
            b = block[:, c]
            q = b if inverse else np.empty((4, len(i)))  # the block's inverse depths
            for k, off in enumerate((0, 1, W, W + 1)):
                at = i + off  # the flat index of the block's k-th pixel
                np.take(inv, at, out=q[k])
                if not inverse:
                    b[k] = np.take(flat, at)
            # a block pixel without depth is NaN in q, so is its position's depth (even at weight 0)
            with np.errstate(divide="ignore", invalid="ignore"):
                zc = 1.0 / (w[0] * q[0] + w[1] * q[1] + w[2] * q[2] + w[3] * q[3])
            z[c] = zc if finite is None else np.where(finite, zc, np.nan)
            inside[c] = ins
        return z, block, inside
