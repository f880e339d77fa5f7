"""The mesh cut into tiles on a grid (rule mesh_tiles, ``results/<ds>/mesh/tiles/``), and a renderer
that loads only the tiles a view reaches (refine.tiles; docs/scaling.md).

Cutting: the grid runs over the two axes along which the mesh extends most (a town's ground: x and y
of synthtown), cells ``tile_size_m`` on a side. Each face goes whole to the cell of its centroid: no
face is clipped, split or repeated, so the tiles together hold exactly the mesh's faces, each with its
own copy of the vertices it uses (same coordinates and colours). A textured mesh (rule mesh_texture)
gives textured tiles: each keeps its faces' texture coordinates into the one atlas, ``texture.png``
beside them, which the renderer reads once. A tile's ``bounds`` in the index are
the box of its faces' vertices — the faces may reach beyond their cell — so a view that sees any part
of a face sees that face's tile's box.

Loading: the tiles whose box meets the view frustum (the pinhole view the renderer draws, from the
camera centre out to the renderer's far plane or ``far_m``) widened by ``margin_deg`` on every side,
for any camera centre within ``margin_m`` of the pose. Before every rendering the renderer checks that
the tiles this exact view meets are loaded, and loads the set anew around the current pose when not
(``reloads`` counts it): the refinement's pose may move as it likes. With ``far_m`` None the rendering
equals the whole mesh's; tiles are fewer only where the scene extends beyond the far plane or behind the
camera.

Levels of detail (``lod_px``): the whole mesh is also pooled on voxel grids of ``lod_voxel_m`` × 1, 2, 4,
... (Open3D's vertex clustering, colours averaged), and each level's faces are cut into the same tiles
(the tile of their centroid's cell), a tile keeping a level where it has fewer than LOD_MIN_REDUCTION of
the faces of its finer level; a textured tile's coarse levels take vertex colours. One grid for the whole
mesh, so tiles at the same level share their border vertices (no cracks); where levels meet, the gap is
about a voxel, which projects to at most ``lod_px`` pixels. A tile then loads at the coarsest level whose voxel projects to at most
``lod_px`` pixels at the tile box's nearest point (the focal length times voxel over distance; the
``margin_m`` nearer when loading, so the camera can move that far before a finer level is due), as
city-scale renderers bound the screen-space error of their tiles. Out to where the coarsest level
applies, the number of faces drawn then grows with the logarithm of the scene's radius instead of its
area (beyond it, with the area again). ``lod_px`` None: every tile at full detail
(the rendering equals the whole mesh's)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from .gl import boxes_hidden, boxes_in_view, frustum_planes, pinhole_for

INDEX = "index.json"
LOD_MIN_REDUCTION = 0.7  # a coarser level is kept only with fewer than this fraction of the finer level's faces
TEXTURE = "texture.png"  # a textured mesh's atlas, which its tiles share (index "texture")
VERSION = 1


@dataclass(frozen=True)
class TileSettings:
    margin_m: float = 5.0
    margin_deg: float = 10.0
    far_m: float | None = None  # None: the renderer's far plane (pyrender's ZFAR; the ray caster has none)
    lod_px: float | None = None  # the coarsest level whose voxel projects to at most this many pixels (None: full detail)
    occlusion: bool = True  # pyrender: load only the tiles not hidden behind the surface of those loaded (exact)

    @classmethod
    def of(cls, settings: "TileSettings | dict | None") -> "TileSettings":
        """``settings`` as TileSettings: given, from its keywords, or the defaults (None)."""
        return cls(**settings) if isinstance(settings, dict) else (settings or cls())

    def approximations(self) -> dict:
        """The settings, under their ``refine`` names, by which the rendering differs from the whole
        mesh's ({} when it does not): a refinement record names them (refpose.refine.job)."""
        named = {"tile_far_m": self.far_m, "tile_lod_px": self.lod_px}
        return {k: v for k, v in named.items() if v is not None}


def grid_axes(V: np.ndarray) -> tuple[int, int]:
    """The two axes along which the vertices extend most, in axis order."""
    ext = V.max(0) - V.min(0)
    a, b = sorted(np.argsort(ext)[-2:].tolist())
    return a, b


def coarse_levels(V, F, C, voxel_m: float, levels: int) -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]:
    """[(voxel, V, F, C)] of the whole mesh pooled on voxel grids of ``voxel_m`` × 1, 2, 4, ... (``levels``
    of them; Open3D's vertex clustering, positions and colours averaged). The whole mesh at once, on one
    grid: a vertex pooled from several tiles' vertices is one vertex, so neighbouring tiles at the same
    level meet without a crack."""
    import open3d as o3d

    from ..io import o3d_mesh

    m = o3d_mesh(V, F, C)
    out = []
    for k in range(levels):
        v = voxel_m * 2**k
        c = m.simplify_vertex_clustering(v, o3d.geometry.SimplificationContraction.Average)
        out.append((v, np.asarray(c.vertices), np.asarray(c.triangles), np.asarray(c.vertex_colors)))
    return out


def _cells(V: np.ndarray, F: np.ndarray, axes, origin: np.ndarray, tile_size_m: float) -> np.ndarray:
    """(faces, 2) grid cell of each face's centroid."""
    return np.floor((V[F].mean(1)[:, axes] - origin) / tile_size_m).astype(np.int64)


def cut_tiles(mesh_path, out_dir, tile_size_m: float, lod_voxel_m: float | None = None, lod_levels: int = 0) -> dict:
    """Cut the PLY mesh ``mesh_path`` into tiles of ``tile_size_m`` in ``out_dir`` (PLY files and
    ``index.json``); returns the index. Each face goes to the cell of its centroid. With ``lod_levels``,
    each tile also gets up to that many coarser levels (:func:`coarse_levels`, in the index as ``lods``)."""
    from .. import io
    from ..mvs.texture import write_textured_ply
    from . import load_render_mesh, own_vertices

    if not tile_size_m > 0:
        raise ValueError(f"tile_size_m must be positive, got {tile_size_m}")
    if lod_levels and not (lod_voxel_m or 0) > 0:
        raise ValueError(f"coarser levels need a positive lod_voxel_m, got {lod_voxel_m}")
    V, F, C, texture = load_render_mesh(mesh_path)
    axes = grid_axes(V)
    origin = np.floor(V[F].mean(1)[:, axes].min(0) / tile_size_m) * tile_size_m
    cell = _cells(V, F, axes, origin, tile_size_m)
    key = cell[:, 0] * (cell[:, 1].max() + 1) + cell[:, 1]
    order = np.argsort(key, kind="stable")  # faces of a tile in the mesh's order
    keys, starts = np.unique(key[order], return_index=True)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if texture is not None:  # one atlas for all the tiles, beside them
        io.write_image(out_dir / TEXTURE, texture[1])
    tile_cells = np.stack([cell[order[s]] for s in starts])
    tile_of = {(int(i), int(j)): k for k, (i, j) in enumerate(tile_cells)}
    levels = []  # per coarser level: (voxel, V, C, each tile's faces)
    for v, Vl, Fl, Cl in coarse_levels(V, F, C, lod_voxel_m, lod_levels) if lod_levels else []:
        cl = _cells(Vl, Fl, axes, origin, tile_size_m)
        # each face to the tile of its centroid's cell, or (a cell with no full-detail face) the nearest tile
        cells_l, inverse = np.unique(cl, axis=0, return_inverse=True)
        owner_cell = np.array([tile_of.get((int(i), int(j)), -1) for i, j in cells_l], np.int64)
        for u in np.flatnonzero(owner_cell < 0):
            owner_cell[u] = int(np.abs(tile_cells - cells_l[u]).sum(1).argmin())
        owner = owner_cell[inverse.ravel()]
        by_owner = np.argsort(owner, kind="stable")  # each tile's faces, in the pooled mesh's order
        bounds = np.searchsorted(owner[by_owner], np.arange(len(tile_cells) + 1))
        levels.append((v, Vl, Cl, [Fl[by_owner[bounds[k] : bounds[k + 1]]] for k in range(len(tile_cells))]))
    tiles = []
    for k, (s, e) in enumerate(zip(starts, list(starts[1:]) + [len(order)])):
        faces = order[s:e]
        ij = cell[faces[0]].tolist()
        used, Ft = own_vertices(F[faces])
        name = f"tile_{ij[0]:04d}_{ij[1]:04d}.ply"
        if texture is not None:  # its faces' texture coordinates, into the shared atlas
            write_textured_ply(out_dir / name, TEXTURE, V[used], Ft, C[used], texture[0][faces])
        else:
            io.write_mesh(out_dir / name, V[used], Ft, C[used])
        lods, lo, hi, finer = [], V[used].min(0), V[used].max(0), len(faces)
        for v, Vl, Cl, per_tile in levels:
            mine = per_tile[k]
            if not len(mine) or len(mine) >= LOD_MIN_REDUCTION * finer:  # kept only where it saves faces
                continue
            lused, llocal = own_vertices(mine)
            lname = f"{name[:-4]}.lod{len(lods) + 1}.ply"
            io.write_mesh(out_dir / lname, Vl[lused], llocal, Cl[lused])
            lods.append({"file": lname, "voxel_m": float(v), "faces": int(len(mine)), "vertices": int(len(lused))})
            lo, hi, finer = np.minimum(lo, Vl[lused].min(0)), np.maximum(hi, Vl[lused].max(0)), len(mine)
        tiles.append(
            {
                "file": name,
                "cell": ij,
                "faces": int(len(faces)),
                "vertices": int(len(used)),
                "bounds": [lo.tolist(), hi.tolist()],  # of every level: a coarse vertex may sit a voxel outside
                "lods": lods,
            }
        )
    index = {
        "version": VERSION,
        "mesh": str(mesh_path),
        "tile_size_m": float(tile_size_m),
        "axes": list(axes),
        "origin": origin.tolist(),
        "faces": int(len(F)),
        "vertices": int(len(V)),
        "texture": TEXTURE if texture is not None else None,
        "lod_voxel_m": float(lod_voxel_m) if lod_levels else None,
        "tiles": tiles,
    }
    io.write_json(out_dir / INDEX, index)
    return index


def read_index(path) -> tuple[Path, dict]:
    """(folder, index) of a tile folder or its index.json; InputError naming the file and what is wrong.
    The tile files must lie in the folder (no path leaves it)."""
    path = Path(path)
    index_path = path / INDEX if path.is_dir() else path
    try:
        index = json.loads(index_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("tile index not found (rule mesh_tiles writes it)", index_path) from None
    except (OSError, ValueError) as e:
        raise InputError(f"not a tile index: {e}", index_path) from None
    if not isinstance(index, dict) or index.get("version") != VERSION or not isinstance(index.get("tiles"), list):
        raise InputError(f"not a version-{VERSION} tile index (rule mesh_tiles)", index_path)
    for i, t in enumerate(index["tiles"]):
        f = t.get("file") if isinstance(t, dict) else None
        b = np.asarray(t.get("bounds"), dtype=float) if isinstance(t, dict) else None
        if not isinstance(f, str) or Path(f).name != f or not f.endswith(".ply"):
            raise InputError(f"tile {i}: 'file' must be a .ply file name in the index's folder, got {f!r}", index_path)
        if b is None or b.shape != (2, 3) or not np.isfinite(b).all():
            raise InputError(f"tile {i} ({f}): 'bounds' must be [[x, y, z], [x, y, z]]", index_path)
        lods = t.get("lods", [])
        ok = isinstance(lods, list) and all(isinstance(x, dict) for x in lods)
        ok = ok and all(
            isinstance(x.get("file"), str) and Path(x["file"]).name == x["file"] and x["file"].endswith(".ply") for x in lods
        )
        voxels = [x.get("voxel_m") for x in lods] if ok else []
        if (
            not ok
            or not all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in voxels)
            or voxels != sorted(voxels)
        ):
            raise InputError(
                f"tile {i} ({f}): 'lods' must list coarser levels {{file: a .ply name in the folder, voxel_m > 0}}, finest first",
                index_path,
            )
    if index.get("texture") not in (None, TEXTURE):
        raise InputError(f"'texture' must be {TEXTURE!r} or null, got {index.get('texture')!r}", index_path)
    return index_path.parent, index


class TiledRenderer:
    """A renderer (``render(camera, pose)`` -> colour, z-depth) of a tiled mesh that holds only the tiles
    the current view reaches (see the module's doc)."""

    def __init__(self, index_path, backend: str = "pyrender", settings: TileSettings | dict | None = None):
        from . import BACKENDS
        from .gl import ZFAR

        self.folder, self.index = read_index(index_path)
        self.settings = TileSettings.of(settings)
        self.bounds = np.asarray([t["bounds"] for t in self.index["tiles"]], float).reshape(-1, 2, 3)
        self.far = self.settings.far_m or (ZFAR if backend == "pyrender" else math.inf)
        self.name = backend
        self._backend_cls = BACKENDS[backend]
        self.backend = None  # created at the first view with tiles
        self.lods = [[x["voxel_m"] for x in t.get("lods", [])] for t in self.index["tiles"]]
        self.loaded: dict[int, int] = {}  # tile -> level (0: full detail)
        self.reloads = 0
        self.tile_reads = 0  # tile files read: a reload reads only the tiles (levels) it did not hold
        self._held: dict = {}  # (tile, level) -> (V, F, C, texture) of the set loaded (a renderer without parts)
        self.faces = 0  # of the tiles loaded
        self.atlas = None  # a textured mesh's atlas, read once (index "texture")

    def tiles_for(self, camera, pose, margin: bool = True) -> dict[int, int]:
        """{tile: level} of the tiles the view of ``camera`` at ``pose`` meets (``margin``: with the
        settings' margins, and the levels for a camera that far nearer); level 0 unless ``lod_px``."""
        s = self.settings
        normals, offsets = frustum_planes(camera, pose, s.margin_deg if margin else 0.0, self.far + (s.margin_m if margin else 0))
        keep = np.flatnonzero(boxes_in_view(self.bounds, normals, offsets, s.margin_m if margin else 0.0))
        if s.lod_px is None or not len(keep):
            return dict.fromkeys(keep.tolist(), 0)
        K = pinhole_for(camera)[0]
        dist = np.maximum(self._distance(keep, pose) - (s.margin_m if margin else 0.0), 0.0)
        # the coarsest level whose voxel projects to at most lod_px pixels: f v / d <= lod_px
        reach = dist * s.lod_px / max(K[0, 0], K[1, 1])  # the largest voxel allowed
        return {int(i): int(np.searchsorted(self.lods[i], r, side="right")) for i, r in zip(keep, reach)}

    def _hidden(self, camera, pose, depth, grow: float, *tiles: np.ndarray) -> list[np.ndarray]:
        """For each array of ``tiles``, which of them are hidden behind the surface ``depth`` (the pinhole
        image of ``camera`` at ``pose`` drawn by the backend), their boxes grown by ``grow`` on every side:
        one test of the depth for all of them."""
        K = pinhole_for(camera)[0]
        boxes = np.concatenate([self.bounds[t] for t in tiles]) + np.array([-grow, grow])[None, :, None]
        return np.split(boxes_hidden(boxes, K, pose, depth), np.cumsum([len(t) for t in tiles])[:-1])

    def _distance(self, tiles: np.ndarray, pose) -> np.ndarray:
        """Each tile's box's distance from the camera centre (0 inside it)."""
        lo, hi = self.bounds[tiles, 0], self.bounds[tiles, 1]
        return np.linalg.norm(np.maximum(np.maximum(lo - pose.center, pose.center - hi), 0.0), axis=1)

    def _ok(self, needed: dict[int, int]) -> bool:
        """Whether every tile of ``needed`` is loaded at its level or a finer one."""
        return all(i in self.loaded and self.loaded[i] <= lv for i, lv in needed.items())

    def _read(self, key: tuple[int, int]):
        """(V, F, C, texture) of tile ``key[0]`` at level ``key[1]`` (0: full detail), read from its file;
        ``texture`` (uv, the shared atlas) for a textured tile's full detail, else None."""
        from ..mvs.texture import read_atlas, read_textured_ply
        from . import load_mesh

        i, level = key
        t = self.index["tiles"][i]
        self.tile_reads += 1
        if self.index.get("texture") is not None and level == 0:
            if self.atlas is None:
                self.atlas = read_atlas(self.folder / INDEX, self.index["texture"])
            V, F, C, uv, _ = read_textured_ply(self.folder / t["file"])
            return V, F, C, (uv, self.atlas)
        return (*load_mesh(self.folder / (t["lods"][level - 1]["file"] if level else t["file"])), None)

    def _faces_of(self, i: int, level: int) -> int:
        t = self.index["tiles"][i]
        return int(t["lods"][level - 1]["faces"] if level else t["faces"])

    def _load(self, tiles: dict[int, int]) -> None:
        """Render the tiles ``tiles`` ({tile: level}) from now on. A renderer with parts (pyrender) keeps
        those it holds and reads only the others; otherwise the tiles are joined into one mesh, those held
        before not read again."""
        keys = [(i, tiles[i]) for i in sorted(tiles)]
        if self.backend is None and hasattr(self._backend_cls, "set_parts"):
            self.backend = self._backend_cls(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3)))
        if hasattr(self.backend, "set_parts"):
            self.backend.set_parts(keys, self._read)
        else:
            held = {k: self._held.get(k) or self._read(k) for k in keys}
            self._held = held
            parts = [held[k] for k in keys]
            if parts:
                offs = np.cumsum([0] + [len(p[0]) for p in parts])[:-1]
                V = np.concatenate([p[0] for p in parts])
                F = np.concatenate([p[1] + o for p, o in zip(parts, offs)])
                C = np.concatenate([p[2] for p in parts])
                texture = None
                if any(p[3] is not None for p in parts):  # NaN coordinates: the vertex colours (coarse levels)
                    uv = [p[3][0] if p[3] is not None else np.full((len(p[1]), 3, 2), np.nan, np.float32) for p in parts]
                    texture = (np.concatenate(uv), self.atlas)
                if self.backend is None:
                    self.backend = self._backend_cls(V, F, C, texture)
                else:
                    self.backend.set_mesh(V, F, C, texture)
        self.loaded = dict(tiles)
        self.faces = sum(self._faces_of(i, lv) for i, lv in keys)
        self.reloads += 1

    def render(self, camera, pose):
        # occlusion culling needs the pinhole depth (pyrender) of every pixel, single-sampled (a
        # multisampled depth is one sample's): the tiles' renderer is created single-sampled
        if self.settings.occlusion and self.name == "pyrender":
            return self._render_visible(camera, pose)
        needed = self.tiles_for(camera, pose, margin=False)
        if self.reloads == 0 or not self._ok(needed):
            self._load(self.tiles_for(camera, pose))
        if self.faces == 0:  # no tile in view: nothing rendered
            return _nothing(camera)
        return self.backend.render(camera, pose)

    def _render_visible(self, camera, pose):
        """The rendering, with only the tiles of the view that are not hidden behind the loaded ones'
        surface loaded (:func:`refpose.render.gl.boxes_hidden`). Draw what is loaded; if a tile of the view
        that is not loaded (or too coarse) is not hidden behind that surface, load it and those within twice
        its distance plus a tile (front to back: the nearer tiles hide the farther ones), drop the loaded
        tiles that are hidden (their boxes grown by the margin) or outside the view with its margins, draw
        again, and repeat until every tile of the view is loaded or hidden. A hidden tile draws no pixel,
        so the image is the whole mesh's (but for which of two faces that tie in depth is drawn first). A
        tile is at a level no coarser than the view asks for (the margin's level when it is loaded).
        Without levels of detail the surface only comes nearer as tiles are added, so a hidden tile stays
        hidden and each round loads a tile; a finer level may lie behind its coarser one, so should the
        rounds not settle, every tile of the view is loaded."""
        needed = self.tiles_for(camera, pose, margin=False)
        if not needed:
            return _nothing(camera)
        # drawn in the pinhole view only (the camera's image is made once, from the last drawing)
        out = self.backend.draw(camera, pose) if self.faces and any(i in self.loaded for i in needed) else None
        wide = None
        for _ in range(len(self.bounds) + 1):  # each round loads a tile: at most every tile once
            todo = np.array([i for i, lv in needed.items() if self.loaded.get(i, lv + 1) > lv], np.int64)
            missing = todo if out is None or not len(todo) else todo[~self._hidden(camera, pose, out[1], 0.0, todo)[0]]
            if not len(missing):
                return self.backend.finish(camera, *out) if out is not None else _nothing(camera)
            wide = wide if wide is not None else self.tiles_for(camera, pose)
            keep = np.array([i for i in self.loaded if i in wide], np.int64)
            if out is not None:  # with those it must load, those a camera within the margin might see: fewer reloads
                todo_hidden, keep_hidden = self._hidden(camera, pose, out[1], self.settings.margin_m, todo, keep)
                todo, keep = todo[~todo_hidden], keep[~keep_hidden]
            near = self._distance(todo, pose)
            take = todo[near <= 2 * self._distance(missing, pose).min() + self.index.get("tile_size_m", 0.0)]
            tiles = {int(i): self.loaded[int(i)] for i in keep}
            tiles.update({int(i): min(wide.get(int(i), needed[int(i)]), needed[int(i)]) for i in take})
            self._load(tiles)
            out = self.backend.draw(camera, pose)
        self._load({**self.loaded, **needed})  # pragma: no cover - levels of detail only
        return self.backend.render(camera, pose)

    def close(self):
        if self.backend is not None and hasattr(self.backend, "close"):
            self.backend.close()


def _nothing(camera):
    """The rendering of no surface: black, depth NaN."""
    return np.zeros((camera.height, camera.width, 3), np.uint8), np.full((camera.height, camera.width), np.nan, np.float32)
