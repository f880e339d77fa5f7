"""Rendering a coloured mesh at a query's camera (intrinsics and distortion included) and pose:
colour and z-depth (camera frame, metres, NaN where no surface). Two interchangeable backends:

* ``pyrender`` — OpenGL rasterization of the vertex-coloured mesh, headless through EGL; rendered as a
  pinhole view with a margin and remapped through the camera's distortion;
* ``raycast`` — Open3D's RaycastingScene (Embree): rays through the distorted pixel centres, colour by
  barycentric interpolation of the vertex colours.

A renderer is created once per job (the mesh is uploaded once) and reused for every render.

This package is the one place that picks PyOpenGL's platform: headless EGL unless the environment
says otherwise. It must be set before OpenGL is first imported, so it is set here, on import of any
``refpose.render`` module, before pyrender is (lazily) imported. :mod:`refpose.render.gl` holds the
OpenGL camera, the pinhole view of a distorted camera and the EGL check, shared with the synthetic
generator's truth renderer."""

from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import contextlib  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from ..cameras import InverseDepthSampler, homogeneous  # noqa: E402
from ..errors import InputError  # noqa: E402
from ..poses import Pose, directions_to_world  # noqa: E402
from .gl import ZFAR, ZNEAR, boxes_in_view, camera_key, draw_in_order, frustum_planes, gl_camera_pose, pinhole_for  # noqa: E402


def load_mesh(path):
    """(vertices (N, 3) float64, faces (M, 3) int64, colours (N, 3) float in 0..1) of a PLY mesh; grey
    where it has no vertex colours. InputError when the file is missing, no PLY file, truncated
    (:func:`refpose.io.read_mesh`) or has no faces."""
    from .. import io

    mesh = io.read_mesh(path)
    if len(mesh.triangles) == 0:
        raise InputError("the mesh has no faces (nothing to render)", path)
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    C = np.asarray(mesh.vertex_colors) if mesh.has_vertex_colors() else np.full((len(V), 3), 0.6)
    return V, F, C


def load_render_mesh(path):
    """(V, F, C, texture) of a mesh to render: ``texture`` (uv (M, 3, 2), atlas (H, W, 3) uint8) where the
    PLY names a texture (rule mesh_texture's ``textured.ply``, refpose.mvs.texture), else None."""
    from ..mvs.texture import read_textured_mesh, texture_name

    if Path(path).is_file() and texture_name(path) is not None:
        V, F, C, uv, atlas = read_textured_mesh(path)
        return V, F, C, (uv, atlas)
    return (*load_mesh(path), None)


def sample_points(img: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear values (N, channels) of the (H, W, channels) image ``img`` at the positions ``xy``
    (N, 2; OpenCV's convention: integer = pixel centre), the border repeated outside it."""
    import cv2

    out = np.zeros((len(xy), img.shape[2]), img.dtype)
    for s in range(0, len(xy), 1 << 20):  # cv2.remap's maps stay below its size limit
        e = min(len(xy), s + (1 << 20))
        n = e - s
        rows = -(-n // 1024)
        m = np.zeros((rows * 1024, 2), np.float32)
        m[:n] = xy[s:e]
        r = cv2.remap(
            img, m[:, 0].reshape(rows, 1024), m[:, 1].reshape(rows, 1024), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        out[s:e] = r.reshape(rows * 1024, -1)[:n]
    return out


def sample_texture(atlas: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear colours (N, 3) uint8 of ``atlas`` at texture coordinates ``uv`` (N, 2; u right, v up,
    0..1), clamped at the atlas's border: what OpenGL's GL_LINEAR sampling with clamping returns."""
    h, w = atlas.shape[:2]
    return sample_points(atlas, np.stack([uv[:, 0] * w - 0.5, (1 - uv[:, 1]) * h - 0.5], 1))


class RaycastRenderer:
    name = "raycast"

    def __init__(self, V, F, C, texture=None):
        self.set_mesh(V, F, C, texture)

    def set_mesh(self, V, F, C, texture=None):
        """Render this mesh from now on (refpose.render.tiles swaps the tiles in view); ``texture``:
        (uv (M, 3, 2), atlas) (:func:`load_render_mesh`), drawn instead of the vertex colours on the
        faces whose coordinates are finite (NaN: the vertex colours; coarse tiles among textured ones)."""
        import open3d as o3d

        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(np.asarray(V, np.float32)), o3d.core.Tensor(np.asarray(F, np.uint32)))
        self.F, self.C, self.texture = np.asarray(F), np.asarray(C, np.float32), texture

    def render(self, camera, pose: Pose):
        import open3d as o3d

        rays_n = pinhole_for(camera)[5]  # (x/z, y/z) of every distorted pixel centre
        d_world = directions_to_world(homogeneous(rays_n), pose.R)
        rays = np.concatenate([np.broadcast_to(pose.center, d_world.shape), d_world], 1).astype(np.float32)
        ans = self.scene.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy()  # along rays with unit z: the z-depth
        hit = np.isfinite(t)
        prim = ans["primitive_ids"].numpy()[hit]
        uv = ans["primitive_uvs"].numpy()[hit]
        h, w = camera.height, camera.width
        depth = np.where(hit, t, np.nan).astype(np.float32).reshape(h, w)
        hit_rgb = np.zeros((len(prim), 3), np.uint8)
        tex = np.zeros(len(prim), bool)
        if self.texture is not None:
            tuv = self.texture[0][prim]  # (n, 3, 2): the hit faces' corner coordinates
            tex = np.isfinite(tuv).all((1, 2))  # the others: vertex colours
            tuv, b = tuv[tex], uv[tex]
            at = (1 - b[:, :1] - b[:, 1:]) * tuv[:, 0] + b[:, :1] * tuv[:, 1] + b[:, 1:] * tuv[:, 2]
            hit_rgb[tex] = sample_texture(self.texture[1], at)
        if not tex.all():  # vertex colours, interpolated only where no texture is drawn
            tri, b = self.F[prim[~tex]], uv[~tex]
            col = (1 - b[:, :1] - b[:, 1:]) * self.C[tri[:, 0]] + b[:, :1] * self.C[tri[:, 1]] + b[:, 1:] * self.C[tri[:, 2]]
            hit_rgb[~tex] = (np.clip(col, 0, 1) * 255 + 0.5).astype(np.uint8)
        rgb = np.zeros((len(t), 3), np.uint8)
        rgb[hit] = hit_rgb
        return rgb.reshape(h, w, 3), depth


CHUNK_FACES = 1 << 16  # faces per chunk the pyrender renderer culls as one (measured in docs/refine.md)


def face_chunks(V, F, max_faces: int) -> list[np.ndarray]:
    """The face indices of ``F`` in compact groups of at most ``max_faces``: the faces split at the median
    of their centroids along the longest side of their box (the centroids' box, cut at each median), again
    and again; each group in face order (none for no face)."""
    F = np.asarray(F)
    if len(F) <= max_faces:
        return [np.arange(len(F))] if len(F) else []
    # three times the centroids (only their order counts), one contiguous array per axis
    axes = [x[F[:, 0]] + x[F[:, 1]] + x[F[:, 2]] for x in np.asarray(V, np.float32).T]
    box = np.array([[x.min() for x in axes], [x.max() for x in axes]], np.float64)
    out, todo = [], [(np.arange(len(F)), box)]
    while todo:
        idx, box = todo.pop()
        if len(idx) <= max_faces:
            out.append(np.sort(idx))
            continue
        axis = int(np.argmax(box[1] - box[0]))
        values = axes[axis][idx]
        half = len(idx) // 2
        order = np.argpartition(values, half)
        low, high = box.copy(), box.copy()
        low[1, axis] = high[0, axis] = values[order[half]]
        todo += [(idx[order[half:]], high), (idx[order[:half]], low)]
    return out


def own_vertices(F) -> tuple[np.ndarray, np.ndarray]:
    """(the vertices the faces ``F`` use, sorted; ``F`` (M, 3) in indices into those): a part of a mesh
    as a mesh of its own (a tile, a chunk)."""
    used, local = np.unique(np.asarray(F), return_inverse=True)
    return used, local.reshape(-1, 3)


def indexed_primitive(V, F, C):
    """A pyrender primitive of the vertex-coloured triangles ``F`` over ``V``, indexed. pyrender's
    ``indices`` setter stores float32, exact only below 2^24 vertices; the indices are kept as uint32
    instead (what pyrender uploads them as), so meshes of any size index exactly."""
    import pyrender

    c8 = (np.clip(np.asarray(C, np.float64), 0, 1) * 255).astype(np.uint8)
    prim = pyrender.Primitive(positions=np.asarray(V, np.float32), indices=np.zeros((1, 3)), color_0=c8)
    prim._indices = np.ascontiguousarray(F, np.uint32)
    return prim


class PyrenderRenderer:
    """``samples``: multisampling of pyrender's framebuffer. pyrender hard-codes 4; refpose renders
    single-sampled by default (0): 1.7× faster on Mesa's llvmpipe at 1600×1200 with 2 M faces, and the
    depth is then taken at the pixel centre."""

    name = "pyrender"

    def __init__(self, V, F, C, texture=None, samples: int = 0):
        import pyrender

        self.scene = pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[1, 1, 1])
        self.parts: dict = {}  # key -> (nodes, their chunks' boxes) (set_parts)
        self.nodes, self.bounds = [], np.zeros((0, 2, 3))
        self.drawn = 0  # chunks drawn by the last render (the others were outside its view)
        self._material = None  # (atlas, its pyrender material): one upload for every part that shares it
        self._meshes_set = 0  # set_mesh's parts: each call a new key
        self.set_mesh(V, F, C, texture)
        self.renderer = pyrender.OffscreenRenderer(64, 64)
        draw_in_order(self.renderer, self.nodes)  # the parts' chunks, in order (set_parts changes it in place)
        self.flags = pyrender.RenderFlags.FLAT | pyrender.RenderFlags.RGBA
        self.samples = int(samples)
        self.depth_offset = DEPTH_SAMPLE_OFFSET if self.samples == 4 else (0.0, 0.0)
        self._sampler = None  # (camera key, InverseDepthSampler of its pinhole image's depth)

    def set_mesh(self, V, F, C, texture=None):
        """Render this mesh from now on, in the same OpenGL context (pyrender frees the buffers of a mesh
        that left the scene at the next render): :meth:`set_parts` with this one, new part."""
        self._meshes_set += 1
        self.set_parts([("mesh", self._meshes_set)], lambda _: (V, F, C, texture))

    def set_parts(self, keys, load) -> None:
        """Render the union of the parts ``keys`` from now on (refpose.render.tiles: a tile at a level is a
        part), drawn in that order: a part this renderer holds is kept as it is, its OpenGL buffers too; the
        others are made from ``load(key)`` -> (V, F, C, texture); those not in ``keys`` leave the scene. With
        ``texture`` (uv (M, 3, 2), atlas): the atlas, sampled bilinearly without mipmaps (the atlas's coarser
        levels would mix neighbouring faces' texels), instead of the vertex colours on the faces whose
        coordinates are finite (NaN: the vertex colours); parts given the same atlas array share one copy.

        A part's faces are drawn in compact chunks of at most CHUNK_FACES (:func:`face_chunks`), each with
        its bounding box; a render draws only the chunks whose box meets its view. On Mesa's llvmpipe the
        vertices are processed on one core, for every face drawn, in view or not: a street-level view of
        the town sees a fraction of it. The chunks outside the view draw no pixel, so the images are the
        same. The new parts are read before the scene changes: a part that fails to load leaves the
        renderer as it was."""
        keys = list(dict.fromkeys(keys))  # each once
        new = {k: load(k) for k in keys if k not in self.parts}
        wanted = set(keys)
        for key in [k for k in self.parts if k not in wanted]:
            for node in self.parts.pop(key)[0]:
                self.scene.remove_node(node)
        for key, part in new.items():
            self.parts[key] = self._part(*part)
        self.nodes[:] = [n for k in keys for n in self.parts[k][0]]
        self.bounds = np.concatenate([self.parts[k][1] for k in keys]) if keys else np.zeros((0, 2, 3))

    def _part(self, V, F, C, texture=None) -> tuple[list, np.ndarray]:
        """(nodes, boxes (k, 2, 3)) of one part's chunks, added to the scene."""
        import pyrender

        F = np.asarray(F)
        V = np.asarray(V, np.float32)  # what pyrender uploads
        Vt = np.ascontiguousarray(V.T)  # one contiguous array per axis: the chunks' boxes, fast
        tex = np.zeros(len(F), bool) if texture is None else np.isfinite(np.asarray(texture[0])).all((1, 2))
        material = None
        if tex.any():
            uv, atlas = texture
            material = self._material_of(atlas)
        nodes, bounds = [], []
        for chunk in face_chunks(V, F, CHUNK_FACES):
            prims = []
            plain = chunk[~tex[chunk]]
            if len(plain):  # the vertex-coloured faces: indexed, each vertex drawn once (no normals: FLAT)
                used, local = own_vertices(F[plain])
                prims.append(indexed_primitive(V[used], local, np.asarray(C)[used]))
            textured = chunk[tex[chunk]]
            if len(textured):  # each face its own corners: texture coordinates are per face corner
                P = V[F[textured]].reshape(-1, 3)
                uvt = np.asarray(uv, np.float32)[textured].reshape(-1, 2)
                prims.append(pyrender.Primitive(positions=P, texcoord_0=uvt, material=material))
            corners = F[chunk].ravel()
            bounds.append([[x[corners].min() for x in Vt], [x[corners].max() for x in Vt]])
            nodes.append(self.scene.add(pyrender.Mesh(prims)))
        return nodes, np.asarray(bounds, float).reshape(-1, 2, 3)

    def _material_of(self, atlas):
        """The material that draws ``atlas``: made once per atlas array."""
        import pyrender

        if self._material is None or self._material[0] is not atlas:
            from OpenGL.GL import GL_CLAMP_TO_EDGE, GL_LINEAR

            sampler = pyrender.Sampler(magFilter=GL_LINEAR, minFilter=GL_LINEAR, wrapS=GL_CLAMP_TO_EDGE, wrapT=GL_CLAMP_TO_EDGE)
            tx = pyrender.Texture(source=np.ascontiguousarray(atlas), source_channels="RGB", sampler=sampler)
            material = pyrender.MetallicRoughnessMaterial(baseColorTexture=tx, metallicFactor=0.0, roughnessFactor=1.0)
            self._material = (atlas, material)
        return self._material[1]

    def _cull(self, camera, pose: Pose) -> None:
        """Draw only the chunks whose box meets the view of ``camera`` at ``pose`` (near to far plane)."""
        normals, offsets = frustum_planes(camera, pose, far=ZFAR)
        seen = boxes_in_view(self.bounds, normals, offsets)
        for node, s in zip(self.nodes, seen):
            node.mesh.is_visible = bool(s)
        self.drawn = int(seen.sum())

    @contextlib.contextmanager
    def _samples(self):
        """pyrender allocates its framebuffer with 4 samples; ask for ``self.samples`` instead while this
        renderer (re)creates it (only this renderer's calls run inside)."""
        import pyrender.renderer as prr

        orig = prr.glRenderbufferStorageMultisample
        prr.glRenderbufferStorageMultisample = lambda target, _samples, fmt, w, h: orig(target, self.samples, fmt, w, h)
        try:
            yield
        finally:
            prr.glRenderbufferStorageMultisample = orig

    def render(self, camera, pose: Pose):
        return self.finish(camera, *self.draw(camera, pose))

    def draw(self, camera, pose: Pose):
        """The pinhole image of ``camera`` at ``pose`` (refpose.render.gl.pinhole_for) as pyrender draws
        it: (rgba, z-depth, 0 where no surface). :meth:`finish` makes the camera's image."""
        import pyrender

        K, w, h = pinhole_for(camera)[:3]
        cam = pyrender.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], znear=ZNEAR, zfar=ZFAR)
        self._cull(camera, pose)
        node = self.scene.add(cam, pose=gl_camera_pose(pose))
        try:
            self.renderer.viewport_width, self.renderer.viewport_height = w, h
            with self._samples():
                rgba, depth = self.renderer.render(self.scene, flags=self.flags)
        finally:
            self.scene.remove_node(node)
        return rgba, depth

    def finish(self, camera, rgba, depth):
        """(colour, z-depth) of ``camera`` from its pinhole image drawn by :meth:`draw`."""
        import cv2

        mx, my = pinhole_for(camera)[3:5]
        rgb = cv2.remap(rgba[..., :3], mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        # with multisampling pyrender reads depth from one sample, not the pixel centre (DEPTH_SAMPLE_OFFSET):
        # sample it where it was taken, bilinearly in inverse depth (exact on planes). Where the 2×2 block
        # around the sample is not one plane (a depth edge) the depth is unknown at sub-pixel level: invalid.
        z, inv, inside = self._depth_sampler(camera, depth.shape, mx, my).inverse(depth)
        with np.errstate(invalid="ignore"):  # |second difference| of inverse depth over the block: 0 on a plane
            planar = inside & (np.abs(inv[0] + inv[3] - inv[1] - inv[2]) <= 1e-3 * inv[0])
        return rgb, np.where(planar, z, np.nan).astype(np.float32).reshape(camera.height, camera.width)

    def _depth_sampler(self, camera, shape, mx, my) -> InverseDepthSampler:
        """The sampler of the pinhole depth at the camera's pixels (where it was taken: ``depth_offset``),
        kept for the next rendering of the same camera."""
        key = (camera_key(camera), shape)
        if self._sampler is None or self._sampler[0] != key:
            dx, dy = self.depth_offset
            self._sampler = (key, InverseDepthSampler(shape, np.stack([(mx - dx).ravel(), (my - dy).ravel()], 1)))
        return self._sampler[1]

    def close(self):
        self.renderer.delete()


# where pyrender's depth is sampled, relative to the pixel centre (OpenCV pixels): sample 0 of the 4×
# multisampled buffer, measured on Mesa llvmpipe (see refpose.synthetic.render)
DEPTH_SAMPLE_OFFSET = (-0.125, 0.375)

BACKENDS = {"pyrender": PyrenderRenderer, "raycast": RaycastRenderer}


def make_renderer(backend: str, mesh_path, tiles=None):
    """The ``backend`` renderer of the mesh ``mesh_path``; with ``tiles`` (refpose.render.tiles.TileSettings)
    ``mesh_path`` is a tile index (rule mesh_tiles) and the renderer loads the tiles each view reaches."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown renderer {backend!r}; choose one of {', '.join(BACKENDS)}")
    if tiles is not None:
        from .tiles import TiledRenderer

        return TiledRenderer(mesh_path, backend, tiles)
    return BACKENDS[backend](*load_render_mesh(mesh_path))
