"""A texture for the mesh, baked from the best-facing day view of each face (rule mesh_texture; the
accuracy issue's "sharper renderings" lever, docs/mvs.md).

The Poisson mesh's vertex colours hold one colour per vertex, about 7 cm apart on synthtown, where a day
photo resolves about 1 cm at 10 m: rendered with vertex colours, a facade's windows and edges are a blur,
and the refinement's keypoints on the rendering land where the blur puts them. The texture keeps the
mesh's geometry and gives each face its own square of texels, ``texel_m`` on a side in the world:

* **Which view.** Rays from every view of the model (one per ``texture_visibility_stride``² pixels, Open3D's
  ray caster) say which face each pixel sees; a face takes its colour from the view in which it covers
  the most pixels, the one that sees it nearest and most squarely, unoccluded; pixels that the photo's
  exposure clipped do not count. A face no view sees keeps its vertex colours. With
  ``texture_pose_sigma_m`` > 0 a view's pixels count × 1 / (1 + (σ / texture_pose_sigma_m)²), where σ is
  the first-order uncertainty of its camera centre from its own observations in the model
  (:func:`view_pose_sigmas`): the texture places each feature where its view's pose puts it, and the
  refinement places a query where the texture puts the scene, so a poorly registered view (a photo
  added with few points) should colour only what no better view sees well. With
  ``texture_blend_views`` K > 1 a face keeps its K best views by that score, and each texel is their
  colours' mean weighted by the scores, over the views that see the texel unoccluded.
* **The atlas.** A face of area a gets a square of s = ⌈√(2a)/texel_m⌉ + 1 texels (2 ≤ s ≤
  ``texture_max_square``); its corners sit at the centres of three corner texels, so the face covers half the
  square and bilinear sampling inside it never reads another face's texels. The squares are packed in
  shelves, one size after the other, into an atlas at most ``texture_max_atlas_px`` on a side (texel_m grows
  when the mesh would need more, and the report says so).
* **Colour.** Each texel centre is a point of the face's plane; it is projected into the face's view
  (its distortion included) and the photo is sampled bilinearly, times the view's exposure gain: the
  photos' auto exposure differs from view to view, so each view's colours are scaled per channel by
  the gain that makes the views agree on the faces they share (:func:`exposure_gains`), and faces of
  neighbouring views meet without a step in brightness. A texel that the view sees behind
  another surface (its depth more than ``texture_occlusion_tolerance`` behind the view's ray-cast depth) takes
  the next of its K views' colours, or the face's vertex colours when none of them sees it.

The result is ``mesh/textured.ply`` — the mesh's vertices and faces with per-face texture coordinates
(MeshLab's ``texcoord`` face property, ``comment TextureFile texture.png``; readers that ignore the
property see the vertex-coloured mesh) — and ``mesh/texture.png``. :func:`read_textured_mesh` reads them
back; the renderers (refpose.render) draw the texture when given such a mesh."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from .conf import TextureConf

log = logging.getLogger(__name__)

TEXTURE_COMMENT = "TextureFile"  # the PLY header comment naming the texture image (MeshLab's)


# --- which view colours each face ------------------------------------------------------------------


def _grid(camera, stride: int) -> np.ndarray:
    """COLMAP pixel positions of every ``stride``-th pixel centre, row-major (h', w')."""
    from ..cameras import COLMAP_FROM_OPENCV

    u, v = np.meshgrid(
        np.arange(0, camera.width, stride) + COLMAP_FROM_OPENCV, np.arange(0, camera.height, stride) + COLMAP_FROM_OPENCV
    )
    return np.stack([u.ravel(), v.ravel()], 1)


SATURATED = 250  # a photo's pixel with a channel at or above this is clipped: no colour for a texture
MIN_SAMPLE_PIXELS = 2  # pixels (at the visibility stride) a face needs in a view to sample its colour there
DARK = 8  # pixels darker than this say nothing about the exposure


def _face_means(samples: list, view: int, prim: np.ndarray, rgb: np.ndarray, n_faces: int) -> None:
    """Append (view, faces, mean colour) for the faces ``view`` sees at MIN_SAMPLE_PIXELS or more of its
    pixels ``rgb`` (their faces ``prim``), dark ones left out."""
    n = np.bincount(prim, minlength=n_faces)
    faces = np.flatnonzero(n >= MIN_SAMPLE_PIXELS)
    if not len(faces):
        return
    mean = np.stack([np.bincount(prim, weights=rgb[:, c].astype(np.float64), minlength=n_faces)[faces] for c in range(3)], 1)
    mean /= n[faces, None]
    keep = (mean >= DARK).all(1)
    samples.append((view, faces[keep].astype(np.int64), mean[keep].astype(np.float32)))


def exposure_gains(samples: list, n_views: int, iterations: int = 4, outlier: float = 0.3) -> np.ndarray:
    """Per view and channel, the gain (n_views, 3) that makes its photo agree with the others: the
    photos' auto exposure (and white balance) differs from view to view, so one face seen by two views
    has two colours. With x_fv the log of a face's mean colour in view v, the log gains g minimise
    Σ w_fv (x_fv + g_v − m_f)² over the faces that several views see, m_f the face's weighted mean;
    eliminating m gives a linear system in g alone (views × views), solved exactly. Iteratively
    reweighted: samples whose residual exceeds ``outlier`` in log (a face that a view sees wrongly:
    an occluder, a reflection) get weight outlier / |residual|. The median view's gain is 1; views
    without shared samples keep gain 1."""
    from scipy import sparse

    gains = np.zeros((n_views, 3))
    if not samples:
        return np.ones((n_views, 3))
    view = np.concatenate([np.full(len(f), v, np.int64) for v, f, _ in samples])
    face = np.concatenate([f for _, f, _ in samples])
    logc = np.log(np.concatenate([m for _, _, m in samples]).astype(np.float64))
    _, fi = np.unique(face, return_inverse=True)
    shared = np.bincount(fi)[fi] >= 2  # only faces two views see compare exposures
    view, logc = view[shared], logc[shared]
    _, fi = np.unique(fi[shared], return_inverse=True)
    if not len(view):
        return np.ones((n_views, 3))
    n_f = int(fi.max()) + 1
    seen = np.bincount(view, minlength=n_views) > 0
    for c in range(3):
        x, w, g = logc[:, c], np.ones(len(view)), np.zeros(n_views)
        for _ in range(iterations):
            S = sparse.csr_matrix((w, (fi, view)), shape=(n_f, n_views))
            W = np.asarray(S.sum(1)).ravel()
            xbar = np.bincount(fi, weights=w * x, minlength=n_f) / W
            A = sparse.diags(np.asarray(S.sum(0)).ravel()) - S.T @ sparse.diags(1.0 / W) @ S
            b = np.bincount(view, weights=w * (x - xbar[fi]), minlength=n_views)
            g = np.linalg.lstsq(A.toarray(), -b, rcond=None)[0]
            m = np.bincount(fi, weights=w * (x + g[view]), minlength=n_f) / W
            r = np.abs(x + g[view] - m[fi])
            w = np.where(r > outlier, outlier / np.maximum(r, 1e-12), 1.0)
        g[seen] -= np.median(g[seen])
        g[~seen] = 0.0
        gains[:, c] = g
    return np.exp(gains)


@dataclass
class FaceViews:
    """What :func:`face_views` finds: per face its ``k`` best views, best first (``view`` (M, k), −1 where
    fewer views see it), their raw pixel counts (``count``) and scores (``score``: pixels × the view's
    weight); per view its ray-cast z-depth at the stride grid (``depths``); the colour samples of
    :func:`exposure_gains` (``samples``)."""

    view: np.ndarray
    count: np.ndarray
    score: np.ndarray
    depths: list
    samples: list

    @property
    def best(self) -> np.ndarray:
        """The best view of each face (−1: none)."""
        return self.view[:, 0]


def _insert_top(view, count, score, k: int, c: np.ndarray, sc: np.ndarray) -> None:
    """Insert view ``k`` (pixel counts ``c``, scores ``sc`` per face) into each face's rows of the best
    views so far (descending score; on a tie the earlier view stays ahead), in place."""
    K = view.shape[1]
    pos = (score >= sc[:, None]).sum(1)
    rows = np.flatnonzero((pos < K) & (sc > 0))
    if not len(rows):
        return
    p = pos[rows][:, None]
    col = np.arange(K)[None]
    src = np.where(col < p, col, np.where(col == p, K, col - 1))  # K: the new entry
    for arr, new in ((view, np.full(len(rows), k)), (count, c[rows]), (score, sc[rows])):
        arr[rows] = np.take_along_axis(np.concatenate([arr[rows], new[:, None].astype(arr.dtype)], 1), src, 1)


def face_views(V, F, views, stride: int, photos=None, weights=None, k: int = 1, threads: int = 0) -> FaceViews:
    """The ``k`` best views of each face (:class:`FaceViews`): ``views`` is a list of (camera, pose)
    (pycolmap camera, refpose Pose); a view's score of a face is the pixels (at the ``stride`` grid) in
    which it sees the face, times its weight. With ``photos`` (view index -> image), a pixel counts only
    where the photo is not clipped (SATURATED): a view whose auto exposure burns a sunlit wall out does
    not colour it; the samples are then (view, faces, mean colour at the face's pixels) of the faces a
    view sees with at least MIN_SAMPLE_PIXELS pixels (:func:`exposure_gains`). ``weights``: one per
    view, > 0 (None: all 1)."""
    import open3d as o3d

    from ..cameras import pixel_rays
    from ..poses import directions_to_world

    if k < 1:
        raise ValueError(f"face_views: k must be at least 1, got {k}")
    scene = o3d.t.geometry.RaycastingScene(nthreads=int(threads))  # 0: every core (Open3D's default)
    scene.add_triangles(o3d.core.Tensor(np.asarray(V, np.float32)), o3d.core.Tensor(np.asarray(F, np.uint32)))
    top = np.full((len(F), k), -1, np.int64)
    count = np.zeros((len(F), k), np.int64)
    score = np.zeros((len(F), k))
    weights = np.ones(len(views)) if weights is None else np.asarray(weights, float)
    if weights.shape != (len(views),) or not (weights > 0).all():
        raise ValueError(f"face_views: one weight > 0 per view ({len(views)}), got {weights.tolist()}")
    depths, samples = [], []
    for v, (camera, pose) in enumerate(views):
        uv = _grid(camera, stride)
        d = directions_to_world(pixel_rays(camera, uv), pose.R)  # unit z in the camera: t_hit is the z-depth
        rays = np.concatenate([np.broadcast_to(pose.center, d.shape), d], 1).astype(np.float32)
        ans = scene.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy()
        prim = ans["primitive_ids"].numpy()
        hit = np.isfinite(t)
        counts = hit
        if photos is not None:
            img = photos(v)[::stride, ::stride].reshape(-1, 3)
            counts = hit & (img.max(-1) < SATURATED)
            _face_means(samples, v, prim[counts].astype(np.int64), img[counts], len(F))
        c = np.bincount(prim[counts].astype(np.int64), minlength=len(F))
        _insert_top(top, count, score, v, c, c * weights[v])
        w = len(np.arange(0, camera.width, stride))
        depths.append(np.where(hit, t, np.inf).astype(np.float32).reshape(-1, w))
    return FaceViews(top, count, score, depths, samples)


def view_pose_sigmas(rec, names) -> dict:
    """{name: σ (metres)} of the registered images ``names`` of the pycolmap model ``rec``: the length of the
    per-axis standard deviations of the camera centre, first order, from the image's own 2D–3D
    observations with the points held fixed (refpose.uncertainty.first_order, with the residuals' σ);
    infinite for an image with fewer than 6 observations or whose estimate fails. Each image draws from
    its own generator (by name), so its σ does not depend on the other images. This leaves out the
    points' own uncertainty. It is smaller than the true error: on synthtown it is 0.13 cm for the
    database images against 1.0 cm of true error, at the median. But it ranks the photos added with few
    points last: the extra day photos have 0.45 cm."""
    from ..poses import image_pose
    from ..uncertainty import first_order, query_rng

    out = {}
    for name in names:
        im = rec.find_image_with_name(name)
        obs = [(p.xy, rec.points3D[p.point3D_id].xyz) for p in im.points2D if p.has_point3D()]
        sigma = math.inf
        if len(obs) >= 6:
            p2, p3 = np.array([o[0] for o in obs], float), np.array([o[1] for o in obs], float)
            try:
                fo = first_order(p2, p3, rec.cameras[im.camera_id], image_pose(im), 200, query_rng(name, 0))
            except (ValueError, np.linalg.LinAlgError) as e:  # a degenerate covariance: no estimate
                log.info(f"{name}: no pose uncertainty ({type(e).__name__}: {e})")
            else:
                if fo["status"] == "ok":
                    sigma = float(np.linalg.norm(fo["sigma_position_m"]))
        out[name] = sigma if math.isfinite(sigma) else math.inf
    return out


def view_weights(sigmas, sigma0: float) -> np.ndarray:
    """1 / (1 + (σ / sigma0)²) of each σ (1 for every view when sigma0 is 0), at least MIN_VIEW_WEIGHT:
    a view without an estimate still colours the faces that no other view sees."""
    s = np.asarray(list(sigmas), float)
    if sigma0 <= 0:
        return np.ones(len(s))
    s = np.where(np.isfinite(s), s, np.inf)  # NaN: no estimate
    with np.errstate(over="ignore"):
        return np.maximum(1.0 / (1.0 + (s / sigma0) ** 2), MIN_VIEW_WEIGHT)


MIN_VIEW_WEIGHT = 1e-6


# --- the atlas -------------------------------------------------------------------------------------


def face_areas(V, F) -> np.ndarray:
    V = np.asarray(V, np.float64)
    return 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)


def square_sizes(areas: np.ndarray, texel_m: float, max_texels: int) -> np.ndarray:
    """Texels on a side of each face's square: the face covers half of it, its corners at the centres
    of three corner texels (so s − 1 texels span a leg)."""
    s = np.ceil(np.sqrt(2 * np.asarray(areas)) / texel_m) + 1
    return np.clip(s, 2, max_texels).astype(np.int64)


def pack(sizes: np.ndarray, max_px: int) -> tuple[np.ndarray, int, int] | None:
    """Shelf packing of squares (largest first, faces of one size in face order): (top-left texel of
    each square (M, 2) as x, y; atlas width; height), or None when no atlas within ``max_px`` holds
    them. The width is the smallest power of two that leaves the atlas no taller than wide."""
    total = float(np.sum(sizes.astype(np.float64) ** 2))
    width = 1 << max(int(math.ceil(math.log2(max(math.sqrt(total), 2)))), int(sizes.max()).bit_length())
    while width <= max_px:
        origin = np.zeros((len(sizes), 2), np.int64)
        y = 0
        for s in np.unique(sizes)[::-1]:
            faces = np.flatnonzero(sizes == s)
            per_row = width // s
            k = np.arange(len(faces))
            origin[faces, 0] = (k % per_row) * s
            origin[faces, 1] = y + (k // per_row) * s
            y += int(math.ceil(len(faces) / per_row)) * s
        if y <= width:
            return origin, width, y
        width *= 2
    return None


def layout(areas: np.ndarray, seen: np.ndarray, conf: TextureConf):
    """(square sizes, origins, width, height, texel_m used): faces no view sees get 2 × 2 squares (their
    vertex colours); texel_m grows by 10 % steps until the atlas fits ``texture_max_atlas_px``."""
    texel = conf.texel_m
    for _ in range(60):
        sizes = np.where(seen, square_sizes(areas, texel, conf.texture_max_square), 2)
        packed = pack(sizes, conf.texture_max_atlas_px)
        if packed is not None:
            return (sizes, *packed, texel)
        texel *= 1.1
    raise ValueError(f"the mesh's {len(areas)} faces do not fit a {conf.texture_max_atlas_px}-pixel atlas even as 2 × 2 squares")


def corner_uvs(origin: np.ndarray, sizes: np.ndarray, width: int, height: int) -> np.ndarray:
    """(M, 3, 2) float32 texture coordinates of each face's corners (u right, v up, 0..1: OpenGL's and
    MeshLab's convention): corner 0 at the centre of the square's top-left texel, 1 of its top-right, 2
    of its bottom-left."""
    x0 = origin[:, 0] + 0.5
    y0 = origin[:, 1] + 0.5
    L = sizes - 1.0
    xy = np.stack([np.stack([x0, y0], 1), np.stack([x0 + L, y0], 1), np.stack([x0, y0 + L], 1)], 1)
    uv = np.empty_like(xy)
    uv[..., 0] = xy[..., 0] / width
    uv[..., 1] = 1.0 - xy[..., 1] / height
    return uv.astype(np.float32)


# --- the colours ------------------------------------------------------------------------------------


def _texel_grid(s: int):
    """(i, j, a, b) of the texels of an s × s square that bilinear sampling inside its face can read:
    a, b the face's barycentric coordinates of corners 1 and 2 at each texel centre (extrapolated on the
    face's plane up to a texel beyond its edge)."""
    j, i = np.mgrid[0:s, 0:s]
    a, b = i / (s - 1), j / (s - 1)
    keep = (a + b) <= 1 + 1.5 / (s - 1)
    return i[keep], j[keep], a[keep], b[keep]


def _vertex_colour(C, F, faces, a, b):
    """Vertex colours interpolated at barycentric (a, b) clipped to the face: (n, k, 3) in 0..1."""
    a, b = np.clip(a, 0, 1), np.clip(b, 0, 1)
    over = np.maximum(a + b, 1.0)
    a, b = a / over, b / over
    c = C[F[faces]]  # (n, 3, 3)
    return (1 - a - b)[None, :, None] * c[:, None, 0] + a[None, :, None] * c[:, None, 1] + b[None, :, None] * c[:, None, 2]


def _photo_colours(P, a, b, camera, pose, depth, img, conf: TextureConf):
    """The photo's colours (k, 3) in 0..1 at the texels (barycentric a, b of the faces P (n, 3, 3)) that
    the view sees, the mask (n·t,) of those texels, and the mask of those it has behind another surface."""
    from ..cameras import COLMAP_FROM_OPENCV, project
    from ..render import sample_points

    X = P[:, None, 0] + a[None, :, None] * (P[:, None, 1] - P[:, None, 0]) + b[None, :, None] * (P[:, None, 2] - P[:, None, 0])
    Xc = X.reshape(-1, 3) @ pose.R.T + pose.t
    z = Xc[:, 2]
    uv = np.full((len(z), 2), -1.0)
    front = z > 1e-6
    if front.any():
        uv[front] = project(camera, Xc[front])
    inside = (
        front
        & np.isfinite(uv).all(1)
        & (uv[:, 0] >= 0)
        & (uv[:, 1] >= 0)
        & (uv[:, 0] < camera.width)
        & (uv[:, 1] < camera.height)
    )
    st = conf.texture_visibility_stride
    gx = np.clip(np.nan_to_num(uv[:, 0] // st).astype(np.int64), 0, depth.shape[1] - 1)
    gy = np.clip(np.nan_to_num(uv[:, 1] // st).astype(np.int64), 0, depth.shape[0] - 1)
    seen = inside & (z <= depth[gy, gx] * (1 + conf.texture_occlusion_tolerance) + 1e-3)
    rgb = sample_points(img, uv[seen] - COLMAP_FROM_OPENCV) / 255.0
    return rgb, seen, inside & ~seen


def bake(V, F, C, views, load_image, conf: TextureConf = TextureConf(), weights=None, threads: int = 0):
    """(atlas (H, W, 3) uint8, uv (M, 3, 2) float32, report) for the mesh (V, F, vertex colours C in
    0..1) from ``views`` (list of (name, camera, pose)) whose photos ``load_image(name)`` returns;
    ``weights``: one per view, as :func:`face_views` takes them (:func:`view_weights`). Each face's
    texels are the mean of its ``texture_blend_views`` best views' colours, each view weighted by its
    score of the face (pixels × weight), over the views that see the texel unoccluded; a texel none of
    them sees keeps the vertex colours. The ray casting runs on ``threads`` threads (0: every core)."""
    t0 = time.perf_counter()
    V, F, C = np.asarray(V, np.float64), np.asarray(F, np.int64), np.asarray(C, np.float64)
    fv = face_views(
        V,
        F,
        [(c, p) for _, c, p in views],
        conf.texture_visibility_stride,
        lambda k: load_image(views[k][0]),
        weights,
        k=conf.texture_blend_views,
        threads=threads,
    )
    best = fv.best
    view_gains = exposure_gains(fv.samples, len(views))
    t1 = time.perf_counter()
    areas = face_areas(V, F)
    sizes, origin, width, height, texel = layout(areas, best >= 0, conf)
    log.info(
        f"{len(F)} faces, {int((best >= 0).sum())} seen by one of {len(views)} views ({t1 - t0:.1f} s); "
        f"atlas {width} × {height} at {texel * 100:.2f} cm per texel, {conf.texture_blend_views} view(s) blended per face"
    )

    def squares(faces):  # (faces, i, j, a, b) of the faces' squares, size by size, in chunks of ~2 M texels
        for s in np.unique(sizes[faces]):
            i, j, a, b = _texel_grid(int(s))
            of_size = faces[sizes[faces] == s]
            for chunk in np.array_split(np.arange(len(of_size)), len(of_size) * len(a) // 2_000_000 + 1):
                yield of_size[chunk], i, j, a, b

    atlas = np.zeros((height, width, 3), np.uint8)
    for chunk, i, j, a, b in squares(np.arange(len(F))):  # the vertex colours everywhere first
        col = _vertex_colour(C, F, chunk, a, b)
        atlas[origin[chunk, 1][:, None] + j[None], origin[chunk, 0][:, None] + i[None]] = np.clip(col * 255 + 0.5, 0, 255).astype(
            np.uint8
        )
    # one view per face writes its colours straight into the atlas; several accumulate them, weighted
    blend = conf.texture_blend_views > 1
    acc = np.zeros((height, width, 3), np.float32) if blend else None  # Σ score × colour of the views that see a texel ...
    wsum = np.zeros((height, width), np.float32) if blend else None  # ... and Σ score
    has = np.zeros((height, width), bool)  # a chosen view sees the texel
    hidden = np.zeros((height, width), bool)  # a chosen view has the texel behind another surface
    gains = {}
    for k in np.unique(fv.view[fv.view >= 0]):  # view by view: each photo is read once
        slot = fv.view == k
        fk = np.flatnonzero(slot.any(1))
        score = fv.score[fk][slot[fk]]  # this view's score of each of those faces (a view holds one slot of a face)
        img = load_image(views[k][0])
        gain = view_gains[k]
        gains[views[k][0]] = np.round(gain, 4).tolist()
        for chunk, i, j, a, b in squares(fk):
            rgb, seen, behind = _photo_colours(V[F[chunk]], a, b, views[k][1], views[k][2], fv.depths[k], img, conf)
            yy = (origin[chunk, 1][:, None] + j[None]).ravel()
            xx = (origin[chunk, 0][:, None] + i[None]).ravel()
            hidden[yy[behind], xx[behind]] = True
            has[yy[seen], xx[seen]] = True
            col = np.minimum(rgb * gain, 1.0)
            if blend:
                w = np.repeat(score[np.searchsorted(fk, chunk)].astype(np.float32), len(a))
                acc[yy[seen], xx[seen]] += col.astype(np.float32) * w[seen, None]
                wsum[yy[seen], xx[seen]] += w[seen]
            else:
                atlas[yy[seen], xx[seen]] = np.clip(col * 255 + 0.5, 0, 255).astype(np.uint8)
    if blend:
        atlas[has] = np.clip(acc[has] / wsum[has, None] * 255 + 0.5, 0, 255).astype(np.uint8)
        del acc, wsum
    uv = corner_uvs(origin, sizes, width, height)
    report = {
        "faces": int(len(F)),
        "faces_seen": int((best >= 0).sum()),
        "views": len(views),
        "blend_views": conf.texture_blend_views,
        "faces_per_view": {views[k][0]: int(n) for k, n in zip(*np.unique(best[best >= 0], return_counts=True))},
        "atlas_px": [int(width), int(height)],
        "texel_m": round(float(texel), 5),
        "texels_from_photos": int(has.sum()),
        "texels_occluded": int((hidden & ~has).sum()),
        "exposure_gains": gains,
        "exposure_gain_range": [float(np.min(list(gains.values()) or [1.0])), float(np.max(list(gains.values()) or [1.0]))],
        "seconds": {"visibility": round(t1 - t0, 1), "total": round(time.perf_counter() - t0, 1)},
    }
    return atlas, uv, report


# --- the files ---------------------------------------------------------------------------------------

_VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
_FACE = np.dtype([("n", "u1"), ("v", "<i4", (3,)), ("m", "u1"), ("uv", "<f4", (6,))])
_HEADER = [
    "ply",
    "format binary_little_endian 1.0",
    "comment TextureFile {texture}",
    "element vertex {vertices}",
    "property float x",
    "property float y",
    "property float z",
    "property uchar red",
    "property uchar green",
    "property uchar blue",
    "element face {faces}",
    "property list uchar int vertex_indices",
    "property list uchar float texcoord",
    "end_header",
]


def write_textured_mesh(ply_path, texture_path, V, F, C, uv, atlas) -> None:
    """``ply_path`` (binary PLY, vertex colours kept, per-face ``texcoord``, naming ``texture_path`` by
    its file name, which must sit beside it) and the atlas ``texture_path`` (PNG), each atomically."""
    from .. import io

    ply_path, texture_path = Path(ply_path), Path(texture_path)
    if texture_path.parent.resolve() != ply_path.parent.resolve():
        raise ValueError(f"the texture {texture_path} must sit beside the mesh {ply_path}")
    io.write_image(texture_path, atlas)
    write_textured_ply(ply_path, texture_path.name, V, F, C, uv)


def write_textured_ply(ply_path, texture_name: str, V, F, C, uv) -> None:
    """The PLY half of :func:`write_textured_mesh`: the mesh naming the atlas ``texture_name`` beside it
    (the tiles of a textured mesh share one atlas: refpose.render.tiles)."""
    from .. import io

    v = np.empty(len(V), _VERTEX)
    for k, c in enumerate("xyz"):
        v[c] = V[:, k]
    rgb = np.clip(np.asarray(C) * 255 + 0.5, 0, 255).astype(np.uint8)
    v["red"], v["green"], v["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    f = np.empty(len(F), _FACE)
    f["n"], f["v"], f["m"], f["uv"] = 3, F, 6, np.asarray(uv, np.float32).reshape(-1, 6)
    head = "\n".join(_HEADER).format(texture=texture_name, vertices=len(V), faces=len(F)) + "\n"
    io.write_bytes(ply_path, head.encode("ascii") + v.tobytes() + f.tobytes())


def texture_name(path) -> str | None:
    """The texture file a PLY header names (``comment TextureFile <name>``), None when it names none."""
    with open(path, "rb") as f:
        head = f.read(1 << 16)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        return None
    return _texture_comment(head[:end].decode("ascii", "replace").splitlines())


def _texture_comment(header_lines) -> str | None:
    for line in header_lines:
        p = line.split(maxsplit=2)
        if len(p) == 3 and p[0] == "comment" and p[1] == TEXTURE_COMMENT:
            return p[2].strip()
    return None


def read_textured_mesh(path):
    """(V (N, 3) float64, F (M, 3) int64, C (N, 3) in 0..1, uv (M, 3, 2) float32, atlas (H, W, 3) uint8)
    of a mesh that :func:`write_textured_mesh` wrote. InputError naming the file when the header is not
    that layout, the file is truncated, a face names a missing vertex, or the texture file is missing,
    not beside the mesh, or unreadable."""
    V, F, C, uv, name = read_textured_ply(path)
    return V, F, C, uv, read_atlas(Path(path), name)


def read_atlas(ply_path: Path, name: str) -> np.ndarray:
    """The atlas ``name`` beside the textured PLY ``ply_path`` (InputError naming the PLY)."""
    from .. import io

    try:
        return io.read_image(ply_path.parent / name)
    except InputError as e:  # named with the mesh: the jobs report the mesh's problem
        raise InputError(f"its texture {ply_path.parent / name}: {e.problem}", ply_path) from None


def read_textured_ply(path):
    """(V, F, C, uv, the atlas's file name) of a PLY that :func:`write_textured_ply` wrote, the atlas not
    read (InputError as :func:`read_textured_mesh`)."""
    path = Path(path)
    if not path.is_file():
        raise InputError("textured mesh not found", path)
    data = path.read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply") or end < 0:
        raise InputError("not a PLY file (no 'ply ... end_header' header)", path)
    lines = data[:end].decode("ascii", "replace").splitlines() + ["end_header"]
    name = _texture_comment(lines)
    try:
        n_v = int(lines[3].split()[2])
        n_f = int(lines[10].split()[2])
    except (IndexError, ValueError):
        n_v = n_f = -1
    expected = "\n".join(_HEADER).format(texture=name, vertices=n_v, faces=n_f).splitlines()
    if name is None or lines != expected:
        raise InputError(
            "not a textured mesh of refpose's layout (binary PLY: vertex x y z red green blue, face "
            "vertex_indices and texcoord lists, a TextureFile comment)",
            path,
        )
    body = memoryview(data)[end + len(b"end_header\n") :]
    need = n_v * _VERTEX.itemsize + n_f * _FACE.itemsize
    if len(body) != need:
        raise InputError(
            f"truncated or corrupt: its header declares {n_v} vertices and {n_f} faces ({need} bytes), the file holds {len(body)}",
            path,
        )
    v = np.frombuffer(body[: n_v * _VERTEX.itemsize], _VERTEX)
    f = np.frombuffer(body[n_v * _VERTEX.itemsize :], _FACE)
    if not ((f["n"] == 3).all() and (f["m"] == 6).all()):
        raise InputError("a face is not a triangle with 3 texture coordinates", path)
    V = np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float64)
    F = f["v"].astype(np.int64)
    bad = np.flatnonzero(((F < 0) | (F >= n_v)).any(1))
    if len(bad):
        raise InputError(f"{len(bad)} of {n_f} faces name a vertex that does not exist (first: face {bad[0]})", path)
    if Path(name).name != name:
        raise InputError(f"its texture {name!r} is not a file name beside the mesh", path)
    C = np.stack([v["red"], v["green"], v["blue"]], 1) / 255.0
    return V, F, C, f["uv"].reshape(-1, 3, 2).copy(), name


def texture_mesh(
    mesh_path, model_path, images_dir, out_ply, out_png, conf: TextureConf = TextureConf(), figure_path=None, threads: int = 0
) -> dict:
    """Rule mesh_texture: bake ``mesh_path``'s texture from the registered images of the COLMAP model
    ``model_path`` (photos under ``images_dir``) into ``out_ply`` and ``out_png``; with ``figure_path``
    also the report's figure (:func:`texture_sheet`); the ray casting on ``threads`` threads (0: every core).
    Returns the bake's report."""
    import pycolmap

    from .. import io
    from ..poses import image_pose
    from ..render import load_mesh

    V, F, C = load_mesh(mesh_path)
    rec = pycolmap.Reconstruction(str(model_path))
    views = sorted(
        ((im.name, rec.cameras[im.camera_id], image_pose(im)) for im in rec.images.values() if im.has_pose), key=lambda v: v[0]
    )
    if not views:
        raise InputError("the model has no registered images to colour the mesh from", model_path)
    weights, sigmas = None, {}
    if conf.texture_pose_sigma_m > 0:
        t0 = time.perf_counter()
        sigmas = view_pose_sigmas(rec, [name for name, _, _ in views])
        weights = view_weights([sigmas[name] for name, _, _ in views], conf.texture_pose_sigma_m)
        sigma_seconds = round(time.perf_counter() - t0, 1)
        low = ", ".join(f"{views[k][0]} {weights[k]:.3g}" for k in np.argsort(weights, kind="stable")[:3])
        log.info(f"pose uncertainty of {len(views)} views: {sigma_seconds} s; the lowest weights: {low}")
    cache: dict = {}

    def load(name):
        if name not in cache:
            cache.clear()
            cache[name] = io.read_image(Path(images_dir) / name)
        return cache[name]

    atlas, uv, report = bake(V, F, C, views, load, conf, weights, threads)
    if weights is not None:
        # no estimate: null, as the uncertainty tables write it; weights to 3 significant digits (the floor is 1e-06)
        report["view_pose_sigma_m"] = {n: round(sigmas[n], 5) if math.isfinite(sigmas[n]) else None for n, _, _ in views}
        report["view_weights"] = {n: float(f"{w:.3g}") for (n, _, _), w in zip(views, weights)}
        report["seconds"]["view_pose_sigmas"] = sigma_seconds
    write_textured_mesh(out_ply, out_png, V, F, C, uv, atlas)
    if figure_path is not None:
        io.write_image(figure_path, texture_sheet(V, F, C, uv, atlas, views, load, report))
    return report


def texture_sheet(V, F, C, uv, atlas, views, load_image, report: dict) -> np.ndarray:
    """The report's figure (refpose.figures.texture_figure): the view that colours the most faces, its
    photo beside the mesh ray cast at its pose with vertex colours and with the texture."""
    from ..figures import texture_figure
    from ..render import RaycastRenderer

    per_view = report["faces_per_view"]
    name = max(sorted(per_view), key=per_view.get)
    _, camera, pose = next(v for v in views if v[0] == name)
    plain = RaycastRenderer(V, F, C).render(camera, pose)[0]
    textured = RaycastRenderer(V, F, C, texture=(uv, atlas)).render(camera, pose)[0]
    return texture_figure(load_image(name), plain, textured, name)
