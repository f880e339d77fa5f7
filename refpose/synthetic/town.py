"""Layout and geometry of the synthetic town, and where its cameras stand.

World frame: metres, z up, ground at z = 0. A town is a plaza (a monument, a kiosk, benches and
street lamps) enclosed by rows of buildings, with streets leaving it; each street is lined by
buildings and closed at its far end. Buildings are boxes whose visible faces carry facade textures
(windows, doors, shop signs, posters), with balconies and hanging signs as protruding details; some
walls are blank and weakly textured, and one street (the *sparse* one) is seen by few database images:
the two failure modes of the paper.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from . import textures as tx

# ---------------------------------------------------------------------------------------------
# presets

# streets leave the plaza in these directions (unit vectors in the ground plane)
DIRS = {"east": (1, 0), "north": (0, 1), "west": (-1, 0), "south": (0, -1)}


@dataclass(frozen=True)
class TownSpec:
    plaza_half: float = 12.0  # plaza is [-P, P]^2
    plaza_depth: float = 10.0  # depth of the buildings around the plaza
    streets: tuple = ("east", "north", "west")
    sparse_street: str | None = "east"
    street_len: float = 20.0
    street_w: float = 8.0
    height_range: tuple = (6.0, 16.0)
    width_range: tuple = (6.0, 11.0)
    depth_range: tuple = (7.0, 11.0)
    px_per_m: float = 64.0  # texture resolution of facades seen from open space
    ground_px_per_m: float = 48.0  # texture resolution of the ground
    back_px_per_m: float = 16.0  # and of walls that face into blocks
    weak_wall_p: float = 0.18  # fraction of blank, weakly textured walls
    balcony_p: float = 0.35
    lamp_spacing: float = 11.0
    details: bool = True


@dataclass(frozen=True)
class ShotSpec:
    """How many images of each kind, and their cameras."""

    n_db: int = 80
    n_sequence: int = 30
    n_paired: int = 12  # night queries with an extra day photo beside them
    n_original: int = 12  # night queries with given (perturbed) initial poses
    db_size: tuple = (1024, 768)
    night_size: tuple = (1600, 1200)
    sparse_db: int = 3  # database images in the sparse street
    eye_height: tuple = (1.45, 1.85)
    plaza_arc: tuple = (0.0, 360.0)  # where plaza database cameras stand (degrees around the centre)
    plaza_inward_every: int = 3  # every n-th plaza view looks inward across the plaza (1: all)
    night_like_db: bool = False  # night queries stand where plaza database views do


PRESETS: dict[str, tuple[TownSpec, ShotSpec]] = {
    "default": (TownSpec(), ShotSpec()),
    "tiny": (
        TownSpec(
            plaza_half=8.0,
            plaza_depth=8.0,
            streets=(),
            sparse_street=None,
            height_range=(6.0, 10.0),
            width_range=(5.0, 8.0),
            px_per_m=40.0,
            back_px_per_m=8.0,
            lamp_spacing=8.0,
            ground_px_per_m=32.0,
        ),
        # a small, densely covered corner: every view looks across the plaza from its southern half,
        # so a dozen small images overlap enough for SfM
        ShotSpec(
            n_db=16,
            n_sequence=4,
            n_paired=2,
            n_original=1,
            db_size=(640, 480),
            night_size=(800, 600),
            sparse_db=0,
            plaza_arc=(160.0, 290.0),
            plaza_inward_every=1,
            night_like_db=True,
        ),
    ),
}


def night_query_names(spec: ShotSpec) -> list[str]:
    """The names of the night queries that ``shots.plan_shots`` makes for ``spec``."""
    return [f"query/night/{i:04d}.jpg" for i in range(1, spec.n_paired + spec.n_original + 1)]


def specs(preset: str = "default", overrides: dict | None = None):
    """(TownSpec, ShotSpec) of ``preset`` with ``overrides`` (fields of either) applied."""
    import dataclasses

    if preset not in PRESETS:
        raise ValueError(f"unknown synthetic preset {preset!r}; known: {', '.join(PRESETS)}")
    town_spec, shot_spec = PRESETS[preset]
    if overrides:
        shot_keys = {f.name for f in dataclasses.fields(shot_spec)}
        shot_spec = dataclasses.replace(
            shot_spec, **{k: (tuple(v) if isinstance(v, list) else v) for k, v in overrides.items() if k in shot_keys}
        )
        town_spec = dataclasses.replace(
            town_spec, **{k: (tuple(v) if isinstance(v, list) else v) for k, v in overrides.items() if k not in shot_keys}
        )
    return town_spec, shot_spec


def query_names(preset: str = "default", overrides: dict | None = None) -> list[str]:
    """The night queries a preset generates, known without generating it (the workflow's static DAG)."""
    return night_query_names(specs(preset, overrides)[1])


# ---------------------------------------------------------------------------------------------
# geometry containers


@dataclass
class Material:
    albedo: np.ndarray | None  # RGB uint8 texture, or None for a plain colour
    glow: np.ndarray | None = None  # RGB uint8 night emission texture (same uv), or None
    color: tuple = (200, 200, 200)  # plain colour (sRGB) when albedo is None
    glow_color: tuple | None = None  # plain emission colour
    repeat: bool = False  # tiled (uv beyond [0, 1])


@dataclass
class Part:
    """Triangles with one material. Vertices are not shared between faces (flat shading)."""

    name: str
    material: str
    V: np.ndarray
    F: np.ndarray
    UV: np.ndarray


@dataclass
class Box:
    x0: float
    y0: float
    x1: float
    y1: float
    z0: float
    z1: float

    def contains_xy(self, x, y, margin=0.0) -> bool:
        return self.x0 - margin <= x <= self.x1 + margin and self.y0 - margin <= y <= self.y1 + margin


@dataclass
class Town:
    spec: TownSpec
    parts: list = field(default_factory=list)
    materials: dict = field(default_factory=dict)
    buildings: list = field(default_factory=list)  # Box footprints (for camera placement)
    obstacles: list = field(default_factory=list)  # other solid boxes (monument, kiosk...)
    lamps: list = field(default_factory=list)  # light positions (x, y, z)
    regions: dict = field(default_factory=dict)  # name -> (x0, y0, x1, y1) of open space
    walls: list = field(default_factory=list)  # (region, kind, centre, normal) of textured facades

    def add(self, name, material, V, F, UV):
        self.parts.append(Part(name, material, np.asarray(V, np.float64), np.asarray(F, np.int64), np.asarray(UV, np.float64)))

    def mesh_arrays(self):
        """All parts concatenated: (V, F, part index per face)."""
        Vs, Fs, ids, off = [], [], [], 0
        for i, p in enumerate(self.parts):
            Vs.append(p.V)
            Fs.append(p.F + off)
            ids.append(np.full(len(p.F), i))
            off += len(p.V)
        return np.concatenate(Vs), np.concatenate(Fs), np.concatenate(ids)

    def is_free(self, x, y, margin=0.8) -> bool:
        return not any(b.contains_xy(x, y, margin) for b in self.buildings + self.obstacles)


def quad(p0, p1, p2, p3, uv=((0, 0), (1, 0), (1, 1), (0, 1))):
    """Quad p0..p3 counter-clockwise seen from its front; uv in the same order."""
    return np.array([p0, p1, p2, p3], np.float64), np.array([[0, 1, 2], [0, 2, 3]]), np.array(uv, np.float64)


def box_faces(b: Box):
    """The 5 faces of a box (no bottom) as (side, corners CCW from outside, width, height).
    Corners are ordered top-left, bottom-left, bottom-right, top-right as seen from outside, so that
    texture row 0 is the top of the wall."""
    x0, y0, x1, y1, z0, z1 = b.x0, b.y0, b.x1, b.y1, b.z0, b.z1
    faces = {
        # normal -y: seen from -y, left is -x
        "-y": [(x0, y0, z1), (x0, y0, z0), (x1, y0, z0), (x1, y0, z1)],
        "+y": [(x1, y1, z1), (x1, y1, z0), (x0, y1, z0), (x0, y1, z1)],
        "-x": [(x0, y1, z1), (x0, y1, z0), (x0, y0, z0), (x0, y0, z1)],
        "+x": [(x1, y0, z1), (x1, y0, z0), (x1, y1, z0), (x1, y1, z1)],
    }
    out = []
    for side, c in faces.items():
        w = abs(x1 - x0) if side in ("-y", "+y") else abs(y1 - y0)
        out.append((side, c, w, z1 - z0))
    top = [(x0, y1, z1), (x0, y0, z1), (x1, y0, z1), (x1, y1, z1)]
    out.append(("top", top, x1 - x0, y1 - y0))
    return out


NORMALS = {"-y": (0, -1, 0), "+y": (0, 1, 0), "-x": (-1, 0, 0), "+x": (1, 0, 0), "top": (0, 0, 1)}


def add_box(town: Town, name: str, b: Box, material: str | dict, uv_scale: float | None = None):
    """Add a box; ``material`` is one key for all faces or {side: key}. With ``uv_scale`` (metres per
    texture repeat) the uv coordinates tile; otherwise each face spans its texture once."""
    for side, c, w, h in box_faces(b):
        key = material.get(side, material.get("*")) if isinstance(material, dict) else material
        if key is None:
            continue
        # pyrender uploads textures bottom row first: v = 1 is texture row 0 (the top of a wall)
        if uv_scale:
            uv = ((0, 1), (0, 1 - h / uv_scale), (w / uv_scale, 1 - h / uv_scale), (w / uv_scale, 1))
        else:
            uv = ((0, 1), (0, 0), (1, 0), (1, 1))
        V, F, UV = quad(*c, uv=uv)
        # our corner order (TL, BL, BR, TR) is counter-clockwise seen from outside
        town.add(f"{name}/{side}", key, V, F, UV)


# ---------------------------------------------------------------------------------------------
# building the town


def build_town(spec: TownSpec, rng: np.random.Generator) -> Town:
    town = Town(spec)
    P, D, W = spec.plaza_half, spec.plaza_depth, spec.street_w
    m = town.materials
    # shared materials
    m["back"] = Material(tx.plaster(64, 64, rng, (190, 185, 175), 0.6), repeat=True)
    m["roof"] = Material(None, color=(90, 70, 60))
    gpx = spec.ground_px_per_m
    m["metal"] = Material(None, color=(60, 62, 66))
    m["lamp_head"] = Material(None, color=(235, 230, 200), glow_color=(255, 210, 140))

    # ground: the plaza with the blocks around it, and each street with its blocks
    ext = P + D
    # each ground area has its own texture spanning it once (no repetition)
    m["ground/plaza"] = Material(tx.ground("cobble", int(2 * ext * gpx), gpx, rng))
    V, F, UV = quad((-ext, -ext, 0), (ext, -ext, 0), (ext, ext, 0), (-ext, ext, 0), uv=((0, 0), (1, 0), (1, 1), (0, 1)))
    town.add("ground/plaza", "ground/plaza", V, F, UV)
    town.regions["plaza"] = (-P, -P, P, P)

    rows = []  # (region, origin, along, normal, length): facades face `normal`
    for side, (dx, dy) in DIRS.items():
        a = np.array([-dy, dx], float)  # along the plaza side, counter-clockwise
        n = -np.array([dx, dy], float)  # facades face the plaza centre
        o = np.array([dx, dy], float) * P
        if side in spec.streets:
            rows.append(("plaza", o - a * P, a, n, P - W / 2))
            rows.append(("plaza", o + a * W / 2, a, n, P - W / 2))
        else:
            rows.append(("plaza", o - a * P, a, n, 2 * P))
    for st in spec.streets:
        dx, dy = DIRS[st]
        d = np.array([dx, dy], float)
        lat = np.array([-dy, dx], float)
        start, L = P + D, spec.street_len
        end = start + L
        # ground of the street and its blocks
        g0 = d * P + D * d - lat * (W / 2 + spec.depth_range[1] + 1)
        corners = [
            g0,
            g0 + d * (L + 12),
            g0 + d * (L + 12) + lat * (W + 2 * spec.depth_range[1] + 2),
            g0 + lat * (W + 2 * spec.depth_range[1] + 2),
        ]
        cs = [(c[0], c[1], 0.0) for c in corners]
        if np.cross(np.r_[corners[1] - corners[0], 0], np.r_[corners[3] - corners[0], 0])[2] < 0:
            cs = cs[::-1]
        lo, hi = np.min(corners, 0), np.max(corners, 0)
        size_m = float(np.max(hi - lo))
        m[f"ground/{st}"] = Material(tx.ground("asphalt", int(size_m * gpx), gpx, rng))
        uv = tuple(((c[0] - lo[0]) / size_m, (c[1] - lo[1]) / size_m) for c in cs)
        town.add(f"ground/{st}", f"ground/{st}", *quad(*cs, uv=uv))
        r0 = d * P - lat * W / 2
        r1 = d * (end + 3) + lat * W / 2
        town.regions[st] = (min(r0[0], r1[0]), min(r0[1], r1[1]), max(r0[0], r1[0]), max(r0[1], r1[1]))
        # rows on both sides, facing the street centre line; the plaza buildings' side walls continue them
        rows.append((st, d * start + lat * W / 2, d, -lat, L))
        rows.append((st, d * start - lat * W / 2, d, lat, L))
        # a building closing the far end
        c = d * (end + 3 + 4)
        half = np.abs(lat) * (W / 2 + 6) + np.abs(d) * 4
        town.buildings.append(
            _building(
                town,
                f"{st}/end",
                Box(c[0] - half[0], c[1] - half[1], c[0] + half[0], c[1] + half[1], 0, rng.uniform(*spec.height_range)),
                rng,
                st,
            )
        )

    for ri, (region, origin, along, normal, length) in enumerate(rows):
        depth_fixed = D if region == "plaza" else None
        pos = 0.0
        k = 0
        while pos < length - 0.5:
            w = rng.uniform(*spec.width_range)
            if length - (pos + w) < spec.width_range[0]:
                w = length - pos
            depth = depth_fixed if depth_fixed else rng.uniform(*spec.depth_range)
            setback = 0.0 if region == "plaza" else rng.choice([0.0, 0.0, 0.3, 0.6])
            p0 = origin + along * pos - normal * setback
            p1 = origin + along * (pos + w) - normal * (setback + depth)
            b = Box(
                min(p0[0], p1[0]), min(p0[1], p1[1]), max(p0[0], p1[0]), max(p0[1], p1[1]), 0.0, rng.uniform(*spec.height_range)
            )
            town.buildings.append(_building(town, f"{region}/r{ri}b{k}", b, rng, region))
            pos += w
            k += 1

    _texture_faces(town, rng)
    if spec.details:
        _plaza_furniture(town, rng)
        _lamps(town, rng)
    return town


def _building(town, name, b: Box, rng, region):
    b.name = name
    b.region = region
    return b


def _texture_faces(town: Town, rng):
    """Give each building's faces materials: facade textures where the face looks onto open space,
    a shared back texture where it faces into a block. Adds balconies and hanging signs."""
    spec = town.spec
    for b in town.buildings:
        mats = {"top": "roof"}
        for side, c, w, h in box_faces(b):
            if side == "top":
                continue
            nrm = np.array(NORMALS[side][:2], float)
            centre = np.mean(np.array(c)[:, :2], axis=0)
            # does this face look onto open space? probe a point 1.5 m in front of it
            probe = centre + 1.5 * nrm
            others = [o for o in town.buildings if o is not b]
            exposed = not any(o.contains_xy(*probe) for o in others) and _in_regions(town, probe, margin=12.0)
            if not exposed:
                mats[side] = "back"
                continue
            key = f"facade/{b.name}/{side}"
            blank = rng.random() < spec.weak_wall_p
            wall = rng.choice(["plaster", "plaster", "brick", "stone"])
            albedo, glow = tx.facade(w, h, spec.px_per_m, rng, wall=wall, shop=rng.random() < 0.8, blank=blank)
            town.materials[key] = Material(albedo, glow if glow.any() else None)
            mats[side] = key
            region = _region_of(town, probe)
            town.walls.append((region, "weak" if blank else wall, np.r_[centre, h / 2], np.r_[nrm, 0.0]))
            if spec.details and not blank:
                _facade_details(town, b, side, c, w, h, nrm, rng)
        add_box(town, b.name, b, mats)


def _in_regions(town, p, margin=0.0):
    return any(
        x0 - margin <= p[0] <= x1 + margin and y0 - margin <= p[1] <= y1 + margin for x0, y0, x1, y1 in town.regions.values()
    )


def _region_of(town, p):
    best, bd = "plaza", np.inf
    for name, (x0, y0, x1, y1) in town.regions.items():
        d = max(x0 - p[0], 0, p[0] - x1) + max(y0 - p[1], 0, p[1] - y1)
        if d < bd:
            best, bd = name, d
    return best


def _facade_details(town, b, side, c, w, h, nrm, rng):
    spec = town.spec
    c = np.array(c)
    bl, br = c[1], c[2]
    right = (br - bl) / max(w, 1e-6)
    n3 = np.r_[nrm, 0.0]
    # balconies on upper floors
    if rng.random() < spec.balcony_p and h >= 6:
        key = f"balcony/{b.name}/{side}"
        town.materials[key] = Material(tx.plaster(32, 64, rng, tuple(int(v) for v in rng.integers(120, 240, 3)), 0.8))
        for f in range(1, int(h // 3)):
            if rng.random() < 0.5:
                continue
            bw = rng.uniform(1.5, 2.6)
            s = rng.uniform(0.3, max(0.4, w - bw - 0.3))
            z = f * 3.0
            p0 = bl + right * s
            p1 = p0 + right * bw + n3 * 0.8
            bx = Box(min(p0[0], p1[0]), min(p0[1], p1[1]), max(p0[0], p1[0]), max(p0[1], p1[1]), z, z + 0.9)
            add_box(town, f"{key}/{f}", bx, key)
    # a hanging sign, perpendicular to the wall
    if rng.random() < 0.4 and w > 3:
        key = f"sign/{b.name}/{side}"
        sw, sh = 0.9, 0.7
        albedo = np.full((int(sh * 80), int(sw * 80), 3), 200, np.uint8)
        glow = np.zeros_like(albedo)
        tx._sign(albedo, glow, 0, 0, albedo.shape[1] - 1, albedo.shape[0] - 1, rng, rng.random() < 0.5)
        town.materials[key] = Material(albedo, glow if glow.any() else None)
        s = rng.uniform(0.5, w - 0.5)
        base = bl + right * s + np.array([0, 0, 3.2])
        p0, p1 = base + n3 * 0.15, base + n3 * (0.15 + sw)
        t = 0.05
        # a thin board: two textured faces (both sides) and edges in metal
        lat = right * t / 2
        bx = Box(*np.minimum(p0 - lat, p1 + lat)[:2], *np.maximum(p0 - lat, p1 + lat)[:2], base[2], base[2] + sh)
        add_box(town, key, bx, {"*": key, "top": "metal"})


def _unique_faces(town, name, b: Box, make, top=None):
    """Materials of a box whose every side has a texture of its own (``make(width_m, height_m)``):
    identical sides would make the object look the same from every direction, and SfM confuse them."""
    mats = {}
    for side, _, w, h in box_faces(b):
        if side == "top" and top is not None:
            mats[side] = top
            continue
        key = f"{name}/{side}"
        albedo, glow = make(w, h)
        town.materials[key] = Material(albedo, glow if glow is not None and glow.any() else None)
        mats[side] = key
    add_box(town, name, b, mats)


def _plaza_furniture(town: Town, rng):
    P = town.spec.plaza_half
    px = town.spec.px_per_m

    def stone(w, h):
        t = tx.wall_material("stone", max(8, int(h * px)), max(8, int(w * px)), px, rng)
        return t, None

    # monument: pedestal, column, capital
    s = 0.18 * P
    for i, (hw, z0, z1) in enumerate([(s, 0, 1.2), (0.35 * s, 1.2, 1.2 + 0.45 * P), (0.55 * s, 1.2 + 0.45 * P, 1.6 + 0.45 * P)]):
        bx = Box(-hw, -hw, hw, hw, z0, z1)
        _unique_faces(town, f"monument/{i}", bx, stone)
        if i == 0:
            town.obstacles.append(bx)
    # a kiosk with shop fronts and signs, off-centre
    kx, ky = 0.55 * P, -0.5 * P
    kb = Box(kx - 1.4, ky - 1.4, kx + 1.4, ky + 1.4, 0, 2.8)
    _unique_faces(town, "kiosk", kb, lambda w, h: tx.facade(w, h, px, rng, wall="plaster", shop=True, lit_p=0.9), top="roof")
    town.obstacles.append(kb)
    # benches
    wood = tx.tint(tx.photo("page"), (140, 90, 50), 0.8)
    for k in range(4 if P > 10 else 2):
        a = k * np.pi / 2 + np.pi / 4
        cx, cy = 0.45 * P * np.cos(a), 0.45 * P * np.sin(a)
        bb = Box(cx - 1.0, cy - 0.25, cx + 1.0, cy + 0.25, 0, 0.45)

        def plank(w, h):
            t = tx.weathering(cv2.resize(wood, (max(8, int(w * px)), max(8, int(h * px)))), px, rng, density=20)
            return t, None

        _unique_faces(town, f"bench/{k}", bb, plank)
        town.obstacles.append(bb)


def _lamps(town: Town, rng):
    spec = town.spec
    P, W = spec.plaza_half, spec.street_w
    spots = []
    for k in range(8 if P > 10 else 4):
        a = k * 2 * np.pi / (8 if P > 10 else 4) + np.pi / 8
        spots.append((0.72 * P * np.cos(a), 0.72 * P * np.sin(a)))
    for st in spec.streets:
        d = np.array(DIRS[st], float)
        lat = np.array([-d[1], d[0]])
        s = P + spec.plaza_depth + 3
        side = 1
        while s < P + spec.plaza_depth + spec.street_len:
            p = d * s + lat * side * (W / 2 - 0.7)
            spots.append(tuple(p))
            s += spec.lamp_spacing
            side = -side
    for i, (x, y) in enumerate(spots):
        pole = Box(x - 0.07, y - 0.07, x + 0.07, y + 0.07, 0, 4.2)
        add_box(town, f"lamp/{i}/pole", pole, "metal")
        head = Box(x - 0.22, y - 0.22, x + 0.22, y + 0.22, 4.2, 4.5)
        add_box(town, f"lamp/{i}/head", head, "lamp_head")
        town.lamps.append((x, y, 4.05))
        town.obstacles.append(Box(x - 0.1, y - 0.1, x + 0.1, y + 0.1, 0, 4.5))
