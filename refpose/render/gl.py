"""The OpenGL side of rendering, shared by the refinement's renderer and the synthetic generator's truth
renderer: the OpenGL camera of a COLMAP pose and pinhole camera, the pinhole view that covers a distorted
camera, and the check that headless (EGL) rendering works. ``PYOPENGL_PLATFORM`` is set once, in
:mod:`refpose.render`, which Python runs before this module."""

from __future__ import annotations

import math

import numpy as np

from ..cameras import pixel_grid, undistortion_map

# OpenGL camera (x right, y up, looking along -z) from COLMAP camera (x right, y down, +z)
GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])
ZNEAR, ZFAR = 0.2, 400.0


def check_egl() -> None:
    """Render one triangle off screen; raises with a hint when headless OpenGL is unavailable."""
    try:
        import pyrender
        import trimesh

        r = pyrender.OffscreenRenderer(16, 16)
        s = pyrender.Scene()
        s.add(pyrender.Mesh.from_trimesh(trimesh.creation.box()))
        s.add(pyrender.IntrinsicsCamera(8, 8, 8, 8), pose=np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 3], [0, 0, 0, 1.0]]))
        _, d = r.render(s)
        r.delete()
        if d.max() <= 0:
            raise RuntimeError("EGL rendering returned an empty depth map")
    except Exception as e:  # pragma: no cover - depends on the machine
        raise RuntimeError(
            f"headless OpenGL rendering failed ({type(e).__name__}: {e}). Install Mesa's EGL "
            "(Debian: apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri) and set PYOPENGL_PLATFORM=egl."
        ) from e


def draw_in_order(renderer, nodes: list) -> None:
    """Make the pyrender ``OffscreenRenderer`` draw the mesh nodes of the list ``nodes`` (as it is at each
    rendering: change it in place), in that order. pyrender draws its scene's mesh nodes in the order of iterating a set
    of them (its sort by the nodes' distance keeps that order among nodes at one position): an order of
    their memory addresses, which changes with what the process did before. Where two faces meet a pixel
    at one depth (within the depth buffer's precision), the one drawn first wins, so an image would
    depend on the process's history; in a fixed order it does not. The list, not its owner, is what the
    renderer keeps: no reference cycle delays the owner's clean-up (pyrender's OffscreenRenderer ends
    the EGL display that other renderers of the process use when it is collected)."""
    renderer._renderer._sorted_mesh_nodes = lambda scene: list(nodes)


def gl_camera_pose(pose) -> np.ndarray:
    """world_from_camera of the OpenGL camera (pyrender's camera node pose) at the COLMAP ``pose``."""
    return np.linalg.inv(pose.matrix) @ GL_FROM_CV


def pinhole_for(camera):
    """A pinhole camera with the same focal lengths whose image covers every ray of ``camera``
    (with distortion) plus a 2-pixel margin: (K, width, height, map_x, map_y, rays), where the maps
    give each distorted pixel's position in the pinhole image (for ``cv2.remap``) and ``rays`` the
    normalised coordinates (x/z, y/z) of every distorted pixel centre. Cached per camera."""
    key = camera_key(camera)
    hit = _PINHOLE_CACHE.get(key)
    if hit is not None:
        return hit
    f = np.asarray(camera.calibration_matrix(), dtype=np.float64)
    fx, fy = f[0, 0], f[1, 1]
    rays = np.asarray(camera.cam_from_img(pixel_grid(camera.width, camera.height)), dtype=np.float64)
    # positions relative to a principal point at (0, 0); shifted below so the margin fits
    mx, my = undistortion_map(camera, np.array([[fx, 0, 0], [0, fy, 0], [0, 0, 1.0]]), rays)
    x0, x1 = np.floor(mx.min()) - 2, np.ceil(mx.max()) + 3
    y0, y1 = np.floor(my.min()) - 2, np.ceil(my.max()) + 3
    K = np.array([[fx, 0, -x0], [0, fy, -y0], [0, 0, 1.0]])
    out = (K, int(x1 - x0), int(y1 - y0), (mx - x0).astype(np.float32), (my - y0).astype(np.float32), rays)
    if len(_PINHOLE_CACHE) > 8:
        _PINHOLE_CACHE.clear()
    _PINHOLE_CACHE[key] = out
    return out


_PINHOLE_CACHE: dict = {}


def camera_key(camera) -> tuple:
    """What makes two pycolmap cameras render alike (model, size, parameters): a cache key."""
    return (camera.model.name, camera.width, camera.height, tuple(np.asarray(camera.params).tolist()))


def frustum_planes(camera, pose, margin_deg: float = 0.0, far: float = math.inf) -> tuple[np.ndarray, np.ndarray]:
    """(normals (k, 3), offsets (k,)) of the world-frame half-spaces n·x + d >= 0 whose intersection is
    the view of the renderer's pinhole image of ``camera`` (refpose.render.gl.pinhole_for, one pixel more
    on every side) at ``pose``, each side turned ``margin_deg`` outwards, from the camera centre to
    ``far`` (inf: no far plane)."""
    K, w, h = pinhole_for(camera)[:3]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    lim = math.radians(89.0)

    def side(t, sign):  # tan of a side's angle from the axis, turned outwards by the margin
        a = math.atan(t) + sign * math.radians(margin_deg)
        return math.tan(min(max(a, -lim), lim))

    tl, tr = side((-1 - cx) / fx, -1), side((w + 1 - cx) / fx, 1)
    tt, tb = side((-1 - cy) / fy, -1), side((h + 1 - cy) / fy, 1)
    n = [[1, 0, -tl], [-1, 0, tr], [0, 1, -tt], [0, -1, tb], [0, 0, 1]]  # x/z > tl, x/z < tr, ..., z > 0
    d = [0.0] * 5
    if math.isfinite(far):
        n.append([0, 0, -1])
        d.append(far)
    n_cam, d_cam = np.asarray(n, float), np.asarray(d)
    # n_c · (R x + t) + d = (Rᵀ n_c) · x + (n_c · t + d)
    return n_cam @ pose.R, n_cam @ pose.t + d_cam


def boxes_in_view(bounds: np.ndarray, normals: np.ndarray, offsets: np.ndarray, grow: float = 0.0) -> np.ndarray:
    """Which boxes ``bounds`` (k, 2, 3), each grown by ``grow`` on every side, are not wholly outside one
    of the half-spaces: every box that meets their intersection is kept (some near its edges that do not,
    too: a superset)."""
    lo, hi = bounds[:, 0] - grow, bounds[:, 1] + grow
    # the corner of each box farthest along each normal
    far_corner = np.where(normals[None] > 0, hi[:, None], lo[:, None])  # (k, planes, 3)
    return ((far_corner * normals[None]).sum(-1) + offsets[None] >= 0).all(1)


HIDDEN_REL, HIDDEN_ABS_M = 1e-3, 0.01  # a box is hidden only this far behind the surface (depth-buffer precision)


def boxes_hidden(bounds: np.ndarray, K: np.ndarray, pose, depth: np.ndarray, block: int = 16) -> np.ndarray:
    """Which boxes ``bounds`` (k, 2, 3) draw no pixel into the rendering whose z-depth is ``depth`` (h, w;
    the pinhole image of ``K`` at ``pose``; 0, NaN or inf: no surface): boxes wholly in front of the
    camera (every corner beyond the near plane) whose projection meets the image, and whose nearest point
    lies behind the surface at every pixel their projection may cover (the corners' bounding rectangle,
    one pixel wider on every side), by HIDDEN_REL of the depth plus HIDDEN_ABS_M. Any face inside such a
    box fails the depth test wherever it lands, against this surface or a nearer one (the surface of more
    faces), so leaving it out changes no pixel: occlusion culling against a depth buffer (the
    hierarchical z-buffer's test, on ``block``-pixel maxima). Boxes outside the image are not hidden."""
    h, w = depth.shape
    d = np.where(np.isfinite(depth) & (depth > 0), depth, np.inf).astype(np.float64)
    gh, gw = -(-h // block), -(-w // block)
    pad = np.full((gh * block, gw * block), -np.inf)  # no pixel there: nothing to be behind
    pad[:h, :w] = d
    far = pad.reshape(gh, block, gw, block).max((1, 3))  # each block's farthest surface
    lo, hi = bounds[:, 0], bounds[:, 1]
    corners = np.stack([np.where(np.array(m, bool), hi, lo) for m in np.ndindex(2, 2, 2)], 1)  # (k, 8, 3)
    cam = corners @ pose.R.T + pose.t
    z = cam[..., 2]
    hidden = np.zeros(len(bounds), bool)
    front = (z > ZNEAR).all(1)
    if not front.any():
        return hidden
    uv = (cam[front] @ K.T)[..., :2] / z[front][..., None]
    u0, v0 = np.floor(uv.min(1).T - 1)
    u1, v1 = np.ceil(uv.max(1).T + 1)
    u0, v0 = np.maximum(u0, 0).astype(np.int64), np.maximum(v0, 0).astype(np.int64)
    u1, v1 = np.minimum(u1, w - 1).astype(np.int64), np.minimum(v1, h - 1).astype(np.int64)
    zmin = z[front].min(1)
    out = np.zeros(len(zmin), bool)
    for i in np.flatnonzero((u0 <= u1) & (v0 <= v1)):
        behind = far[v0[i] // block : v1[i] // block + 1, u0[i] // block : u1[i] // block + 1].max()
        out[i] = zmin[i] > behind * (1 + HIDDEN_REL) + HIDDEN_ABS_M
    hidden[front] = out
    return hidden
