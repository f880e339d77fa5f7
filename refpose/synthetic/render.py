"""Truth renderer of the synthetic town.

Rasterization with pyrender (headless EGL) gives each pixel's albedo, night emission and z-depth;
Open3D ray casting on the same triangles gives exact surface normals and the sun's shadows; lighting
is then computed per pixel (deferred shading), so that any number of street lamps can light the night.
Images are rendered as pinhole views with a margin and remapped through the camera's distortion
(pycolmap's camera model), so every pixel shows exactly the ray that COLMAP's model assigns to it.

One :class:`TruthRenderer` is created per job and reused for every image.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..cameras import homogeneous, pinhole_rays, pixel_grid
from ..poses import Pose, directions_to_world
from ..render.gl import ZFAR, ZNEAR, draw_in_order, gl_camera_pose, pinhole_for


def srgb_to_linear(x):
    return np.power(np.clip(x, 0, 1), 2.2, dtype=np.float32)


def linear_to_srgb(x):
    return np.power(np.clip(x, 0, 1), 1 / 2.2, dtype=np.float32)


class TruthRenderer:
    """Renders the town by day or by night at any camera (pycolmap) and pose."""

    def __init__(self, town, sun_elevation_deg=42.0, sun_azimuth_deg=35.0):
        import open3d as o3d
        import pyrender

        self.town = town
        V, F, _ = town.mesh_arrays()
        self.V, self.F = V, F
        self.ray_scene = o3d.t.geometry.RaycastingScene(
            nthreads=1
        )  # a deterministic BVH: ties at shared edges resolve alike in every run
        self.ray_scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
        el, az = np.radians(sun_elevation_deg), np.radians(sun_azimuth_deg)
        self.sun = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        self.lamps = np.asarray(town.lamps, np.float64).reshape(-1, 3)
        self._tex_cache = {}  # id(texture array) -> pyrender.Texture, shared by parts of one material
        # one scene holds both layers (albedo by day and night, emission at night); a pass shows one
        # layer, so switching passes never re-uploads textures
        self.scene = pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[1, 1, 1])
        self.layers = {"albedo": [], "glow": []}
        self._nodes = []  # the order of drawing (refpose.render.gl.draw_in_order)
        for part in town.parts:
            mat = town.materials[part.material]
            m = self._mesh(part, mat.albedo, mat.color, mat.repeat)
            self._nodes.append(self.scene.add(m))
            self.layers["albedo"].append(m)
            if mat.glow is not None or mat.glow_color is not None:
                g = self._mesh(part, mat.glow, mat.glow_color or (0, 0, 0), mat.repeat)
            else:
                g = self._mesh(part, None, (0, 0, 0), False)
            g.is_visible = False
            self._nodes.append(self.scene.add(g))
            self.layers["glow"].append(g)
        self.renderer = pyrender.OffscreenRenderer(64, 64)
        # in a fixed order, so that depth ties (edges where walls meet the ground) resolve alike in every
        # run: byte-identical images for a seed
        draw_in_order(self.renderer, self._nodes)
        self._flags = pyrender.RenderFlags.FLAT | pyrender.RenderFlags.RGBA

    def _mesh(self, part, image, color, repeat):
        import pyrender

        if image is not None:
            key = id(image)
            tex = self._tex_cache.get(key)
            if tex is None:
                sampler = pyrender.Sampler(
                    wrapS=pyrender.GLTF.REPEAT if repeat else pyrender.GLTF.CLAMP_TO_EDGE,
                    wrapT=pyrender.GLTF.REPEAT if repeat else pyrender.GLTF.CLAMP_TO_EDGE,
                )
                # RGBA: 4-byte texels keep every row aligned (pyrender leaves GL_UNPACK_ALIGNMENT at 4,
                # which shears RGB textures whose rows are not a multiple of 4 bytes and reads past
                # their end)
                rgba = np.concatenate([image[..., :3], np.full(image.shape[:2] + (1,), 255, np.uint8)], axis=2)
                tex = pyrender.Texture(source=np.ascontiguousarray(rgba, dtype=np.uint8), source_channels="RGBA", sampler=sampler)
                self._tex_cache[key] = tex
            mat = pyrender.MetallicRoughnessMaterial(
                baseColorTexture=tex, baseColorFactor=[1.0, 1.0, 1.0, 1.0], doubleSided=False
            )
            prim = pyrender.Primitive(
                positions=part.V.astype(np.float32),
                indices=part.F.astype(np.uint32),
                texcoord_0=part.UV.astype(np.float32),
                material=mat,
            )
        else:
            c = [v / 255.0 for v in color] + [1.0]
            mat = pyrender.MetallicRoughnessMaterial(baseColorFactor=c, doubleSided=False)
            prim = pyrender.Primitive(positions=part.V.astype(np.float32), indices=part.F.astype(np.uint32), material=mat)
        return pyrender.Mesh([prim])

    # --- passes ---------------------------------------------------------------------------

    def _raster(self, layer, K, w, h, pose: Pose):
        import pyrender

        scene = self.scene
        for name, meshes in self.layers.items():
            for m in meshes:
                m.is_visible = name == layer

        cam = pyrender.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], znear=ZNEAR, zfar=ZFAR)
        node = scene.add(cam, pose=gl_camera_pose(pose))
        try:
            self.renderer.viewport_width, self.renderer.viewport_height = w, h
            rgba, depth = self.renderer.render(scene, flags=self._flags)
        finally:
            scene.remove_node(node)
        return rgba, depth

    def _rays(self, K, w, h, pose: Pose):
        d_world = directions_to_world(pinhole_rays(K, pixel_grid(w, h)), pose.R)
        o = np.broadcast_to(pose.center, d_world.shape)
        return np.concatenate([o, d_world], 1).astype(np.float32), d_world

    def geometry(self, K, w, h, pose: Pose):
        """Ray-cast z-depth (t along rays with unit z), world points and normals (facing the camera)."""
        import open3d as o3d

        rays, d_world = self._rays(K, w, h, pose)
        ans = self.ray_scene.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy().astype(np.float64)
        hit = np.isfinite(t)
        n = ans["primitive_normals"].numpy().astype(np.float64)
        flip = np.sum(n * d_world, 1) > 0
        n[flip] *= -1
        t[~hit] = 0
        P = pose.center + d_world * t[:, None]
        return t.reshape(h, w), P.reshape(h, w, 3), n.reshape(h, w, 3), hit.reshape(h, w)

    def cast_depth(self, center, d_world):
        """z-depth along rays ``d_world`` (N, 3) whose camera-frame z component is 1; 0 where nothing is hit."""
        import open3d as o3d

        rays = np.concatenate([np.broadcast_to(center, d_world.shape), d_world], 1).astype(np.float32)
        t = self.ray_scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        return np.where(np.isfinite(t), t, 0).astype(np.float32)

    def shadow(self, P, n, hit, direction):
        import open3d as o3d

        idx = np.flatnonzero(hit.ravel())
        o = P.reshape(-1, 3)[idx] + n.reshape(-1, 3)[idx] * 0.02
        facing = n.reshape(-1, 3)[idx] @ direction > 0
        rays = np.concatenate([o, np.broadcast_to(direction, o.shape)], 1).astype(np.float32)
        occ = self.ray_scene.test_occlusions(o3d.core.Tensor(rays)).numpy()
        lit = np.zeros(hit.size, bool)
        lit[idx] = facing & ~occ
        return lit.reshape(hit.shape)

    # --- images ---------------------------------------------------------------------------

    def render(self, camera, pose: Pose, mode: str, rng: np.random.Generator, exposure_seed: float = 0.0):
        """Linear RGB radiance (H, W, 3 float32, before the sensor) and z-depth (H, W float32, 0 for
        sky) at the pixels of ``camera`` (pycolmap, distortion included), and the sky mask."""
        K, w, h, mx, my, rays = pinhole_for(camera)
        rgba, _ = self._raster("albedo", K, w, h, pose)
        albedo = srgb_to_linear(rgba[..., :3].astype(np.float32) / 255.0)
        alpha = rgba[..., 3].astype(np.float32) / 255.0
        _, P, n, hit = self.geometry(K, w, h, pose)
        if mode == "day":
            lit = self.shadow(P, n, hit, self.sun)
            cos_s = np.clip(n @ self.sun, 0, 1)
            sun = 1.7 * cos_s * lit
            amb = 0.36 * (0.6 + 0.4 * np.clip(n[..., 2], 0, 1))
            irr = (sun + amb)[..., None] * np.array([1.0, 0.97, 0.92], np.float32) + amb[..., None] * np.array(
                [-0.03, 0.0, 0.06], np.float32
            )
            radiance = albedo * irr
        elif mode == "night":
            glow_rgba, _ = self._raster("glow", K, w, h, pose)
            glow = srgb_to_linear(glow_rgba[..., :3].astype(np.float32) / 255.0)
            irr = np.zeros_like(albedo) + np.float32(0.002)
            cam_c = pose.center
            near = self.lamps[np.linalg.norm(self.lamps[:, :2] - cam_c[:2], axis=1) < 45.0]
            warm = np.array([1.0, 0.72, 0.42], np.float32)
            P32, n32 = P.astype(np.float32), n.astype(np.float32)
            lamp_irr = np.zeros(P.shape[:2], np.float32)
            for lamp in near.astype(np.float32):
                L = lamp - P32
                d2 = np.einsum("ijk,ijk->ij", L, L)
                inv_d = 1.0 / np.sqrt(d2)
                cos = np.clip(np.einsum("ijk,ijk->ij", n32, L) * inv_d, 0, 1)
                cone = 0.25 + 0.75 * np.clip(-L[..., 2] * inv_d, 0, 1)  # lamps shine downwards
                lamp_irr += 4.0 * cos * cone / (d2 + 0.5)
            irr = irr + lamp_irr[..., None] * warm
            radiance = albedo * irr + 0.45 * glow
        else:
            raise ValueError(f"mode must be 'day' or 'night', got {mode!r}")
        radiance = (radiance * alpha[..., None]).astype(np.float32)
        # distorted image: remap the pinhole view through the camera model
        out = cv2.remap(radiance, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        cov = cv2.remap(alpha, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        # z-depth exactly at the distorted pixel centres, by ray casting the same triangles
        # (pyrender's depth comes from one MSAA sample, off the pixel centre; its colour is centred)
        d = directions_to_world(homogeneous(rays), pose.R)
        depth = self.cast_depth(pose.center, d).reshape(camera.height, camera.width)
        # sky behind everything
        elev = (d[:, 2] / np.linalg.norm(d, axis=1)).reshape(camera.height, camera.width)
        from .textures import sky

        s = sky(camera.height, camera.width, elev, rng, night=(mode == "night"))
        out = out + (1 - cov)[..., None] * s
        return out.astype(np.float32), depth, cov

    def close(self):
        self.renderer.delete()
