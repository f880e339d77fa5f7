"""Where the synthetic town's cameras stand: database images along the streets and around the
plaza, a day sequence, night queries, and extra day photos taken beside some night queries."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..cameras import make_camera
from ..poses import Pose, axis_angle_to_rotmat, directions_to_world, perturb
from ..visibility import views_seeing, window_camera
from .town import DIRS, night_query_names

# Queries must show surfaces that day cameras see in this window of normalised image coordinates
# (|x/z| < 0.55, |y/z| < 0.4): inside the image of every day camera the generator places (the widest
# focal length, 0.85 × the width at 4:3, reaches 0.59 × 0.44), away from its borders, where features
# and stereo are weakest. A stricter demand than what the evaluation counts as seen (the whole image).
COVER_WINDOW = window_camera(0.55, 0.4)


@dataclass
class Shot:
    name: str
    kind: str  # db | sequence | extra | night
    pose: Pose
    camera: object  # pycolmap.Camera
    region: str
    pair: str | None = None  # extra day photo <-> night query
    initial: Pose | None = None  # given initial pose (original night queries)


def view_pose(center, yaw_deg, pitch_deg=0.0, roll_deg=0.0) -> Pose:
    """Camera at ``center`` looking horizontally along ``yaw`` (degrees from +x, counter-clockwise),
    tilted up by ``pitch`` and rolled by ``roll``."""
    yaw = np.radians(yaw_deg)
    fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    base = Pose.look_at(center, np.asarray(center) + fwd)
    # pitch about the camera x axis (negative = up, since y points down), then roll about z
    Rp = axis_angle_to_rotmat([1, 0, 0], np.radians(-pitch_deg))
    Rr = axis_angle_to_rotmat([0, 0, 1], np.radians(roll_deg))
    return Pose.from_center(Rr @ Rp @ base.R, center)


class Planner:
    def __init__(self, town, spec, rng, ray_scene):
        self.town, self.spec, self.rng, self.rays = town, spec, rng, ray_scene
        self.cover: list = []  # (COVER_WINDOW, pose) of the day cameras (database, sequence) that queries must be covered by

    # -- checks ------------------------------------------------------------------------------
    def view_ok(self, pose: Pose, min_hit=0.5, depth_range=(2.5, 35.0)) -> bool:
        import open3d as o3d

        u, v = np.meshgrid(np.linspace(-0.5, 0.5, 24), np.linspace(-0.37, 0.37, 18))
        d = directions_to_world(np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1), pose.R)
        rays = np.concatenate([np.broadcast_to(pose.center, d.shape), d], 1).astype(np.float32)
        t = self.rays.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        hit = np.isfinite(t) & (t < 60)
        if hit.mean() < min_hit:
            return False
        med = np.median(t[hit])
        return bool(depth_range[0] <= med <= depth_range[1]) and float(np.min(t[hit])) > 0.8

    def covered(self, pose: Pose, min_fraction=0.6, min_views=2, max_dist=30.0, max_incidence=70.0) -> bool:
        """Is most of what ``pose`` sees also seen by ``min_views`` database or sequence cameras (in the
        central window of their view, :data:`COVER_WINDOW`, unoccluded, within ``max_dist`` and less than
        ``max_incidence`` degrees off the surface normal: :func:`refpose.visibility.views_seeing`, the
        test the ground-truth evaluation counts with)? A benchmark's queries show places its reference
        model covers; views of surfaces no day image sees could be neither registered nor refined by
        anybody."""
        import open3d as o3d

        if not self.cover:
            return True
        u, v = np.meshgrid(np.linspace(-0.45, 0.45, 12), np.linspace(-0.33, 0.33, 9))
        d = directions_to_world(np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1), pose.R)
        rays = np.concatenate([np.broadcast_to(pose.center, d.shape), d], 1).astype(np.float32)
        ans = self.rays.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy()
        hit = np.isfinite(t) & (t < 60)
        if hit.sum() < 10:
            return False
        X = pose.center + d[hit] * t[hit, None]
        N = ans["primitive_normals"].numpy()[hit]
        count = views_seeing(X, N, self.cover, self.rays, min_depth=0.5, max_dist=max_dist, max_incidence_deg=max_incidence)
        return bool(np.mean(count >= min_views) >= min_fraction)

    def free(self, xy, margin=0.6) -> bool:
        return self.town.is_free(xy[0], xy[1], margin)

    def eye(self):
        return self.rng.uniform(*self.spec.eye_height)

    def try_view(self, make, tries=60, what="a camera", covered=False, **kw):
        for _ in range(tries):
            pose = make()
            if (
                pose is not None
                and self.free(pose.center[:2])
                and self.view_ok(pose, **kw)
                and (not covered or self.covered(pose))
            ):
                return pose
        raise RuntimeError(f"could not place {what} with a valid view in {tries} tries; the layout is too tight")

    # -- cameras -----------------------------------------------------------------------------
    def camera(self, kind, size):
        w, h = size
        r = self.rng
        if kind == "db":
            f, k = (0.85 * w, -0.03) if r.random() < 0.6 else (0.72 * w, 0.02)
        elif kind == "sequence":
            f, k = 0.65 * w, -0.04
        elif kind == "extra":
            f, k = 0.9 * w, 0.015
        else:
            f, k = r.uniform(0.75, 1.0) * w, r.uniform(-0.04, 0.03)
        return make_camera("SIMPLE_RADIAL", w, h, [round(f, 3), w / 2, h / 2, round(k, 4)])

    # -- database ----------------------------------------------------------------------------
    def db_shots(self):
        town, spec = self.town, self.spec
        streets = list(town.spec.streets)
        sparse = town.spec.sparse_street
        dense_streets = [s for s in streets if s != sparse]
        n_sparse = spec.sparse_db if sparse else 0
        n_rest = spec.n_db - n_sparse
        n_plaza = n_rest if not dense_streets else int(round(0.45 * n_rest))
        per_street = [(n_rest - n_plaza) // max(1, len(dense_streets))] * len(dense_streets)
        for i in range((n_rest - n_plaza) - sum(per_street)):
            per_street[i] += 1
        poses = []
        # plaza: outward oblique views from an inner ring, inward views across from an outer ring
        for i in range(n_plaza):
            poses.append(("plaza", self.try_view(self.plaza_view(i, n_plaza), tries=300, what=f"plaza database image {i + 1}")))
        for st, n in zip(dense_streets, per_street):
            poses += [(st, p) for p in self.street_views(st, n)]
        if sparse:
            poses += [(sparse, p) for p in self.street_views(sparse, n_sparse)]
        return poses

    def plaza_view(self, i, n):
        """A maker of the i-th of n plaza views (on the arc ``spec.plaza_arc``)."""
        r, spec = self.rng, self.spec
        P = self.town.spec.plaza_half
        a0, a1 = np.radians(spec.plaza_arc)
        span = a1 - a0
        th0 = a0 + span * (i + 0.5) / n
        inward = spec.plaza_inward_every == 1 or i % spec.plaza_inward_every == spec.plaza_inward_every - 1

        def make():
            th = th0 + r.uniform(-1.0, 1.0) * span / n
            rad = (r.uniform(0.6, 0.85) if inward else r.uniform(0.25, 0.55)) * P
            c = np.array([rad * np.cos(th), rad * np.sin(th), self.eye()])
            yaw = np.degrees(th) + (180 + r.uniform(-35, 35) if inward else r.uniform(-40, 40))
            return view_pose(c, yaw, r.uniform(2, 12), r.uniform(-2, 2))

        return make

    def street_axis(self, st):
        tsp = self.town.spec
        d = np.array(DIRS[st], float)
        s0 = tsp.plaza_half - 2.0
        s1 = tsp.plaza_half + tsp.plaza_depth + tsp.street_len - 1.0
        return d, s0, s1

    def street_views(self, st, n):
        r = self.rng
        d, s0, s1 = self.street_axis(st)
        lat = np.array([-d[1], d[0]])
        yaw_d = np.degrees(np.arctan2(d[1], d[0]))
        out = []
        n_pos = int(np.ceil(n / 2))
        for i in range(n):
            k = i // 2

            def make(k=k, i=i):
                s = s0 + (s1 - s0) * (k + 0.5 + r.uniform(-0.3, 0.3)) / max(1, n_pos)
                c2 = d * s + lat * r.uniform(-1.3, 1.3)
                c = np.array([c2[0], c2[1], self.eye()])
                if n_pos <= 3 or (i % 6 == 5):
                    yaw = yaw_d + (0 if r.random() < 0.5 else 180) + r.uniform(-12, 12)
                else:
                    yaw = yaw_d + (40 if i % 2 == 0 else -40) + r.uniform(-10, 10)
                return view_pose(c, yaw, r.uniform(3, 12), r.uniform(-2, 2))

            out.append(self.try_view(make, what=f"{st} street database image {i + 1}"))
        return out

    # -- sequence ----------------------------------------------------------------------------
    def sequence_shots(self, n):
        r = self.rng
        st = self.town.spec.sparse_street
        if st:
            d, s0, s1 = self.street_axis(st)
            yaw_d = np.degrees(np.arctan2(d[1], d[0]))
            path = [(d * (s0 - 3 + (s1 - s0 + 1) * i / max(1, n - 1)), yaw_d) for i in range(n)]
        else:
            # along the arc the database views cover, looking across the plaza
            P = self.town.spec.plaza_half
            a0, a1 = np.radians(self.spec.plaza_arc)
            path = []
            for i in range(n):
                th = a0 + (a1 - a0) * (0.15 + 0.7 * i / max(1, n - 1))
                path.append((0.62 * P * np.array([np.cos(th), np.sin(th)]), np.degrees(th) + 180))
        out = []
        for i, (c2, yaw0) in enumerate(path):
            pan = 38 * np.sin(2 * np.pi * i / 9.0)

            def make(c2=c2, yaw0=yaw0, pan=pan):
                c = np.array([c2[0] + r.uniform(-0.8, 0.8), c2[1] + r.uniform(-0.8, 0.8), 1.6])
                return view_pose(c, yaw0 + pan + r.uniform(-5, 5), 6 + r.uniform(-2, 2), r.uniform(-1.5, 1.5))

            out.append(self.try_view(make, min_hit=0.35, what=f"sequence frame {i + 1}"))
        return out

    # -- night queries and their day photos ----------------------------------------------------
    def night_pose(self, want_region=None):
        r, town = self.rng, self.town
        if self.spec.night_like_db:
            return self.try_view(self.plaza_view(int(r.integers(8)), 8), tries=300, what="a night query", covered=True)
        # queries show textured facades (blank walls may still be in view, at the side)
        walls = [w for w in town.walls if (want_region is None or w[0] == want_region) and w[1] != "weak"]

        def make():
            # stand in the open space in front of a wall, a few metres out and along it, and look back
            # at it obliquely (streets are too narrow for frontal views from afar)
            region, kind, centre, normal = walls[int(r.integers(len(walls)))]
            along = np.array([-normal[1], normal[0], 0]) * (1 if r.random() < 0.5 else -1)
            c = centre + normal * r.uniform(2.5, 7.0) + along * r.uniform(3.0, 14.0)
            c[2] = self.eye()
            look = centre + along * r.uniform(-2, 2) - c
            yaw = np.degrees(np.arctan2(look[1], look[0])) + r.uniform(-15, 15)
            return view_pose(c, yaw, r.uniform(2, 12), r.uniform(-3, 3))

        return self.try_view(make, tries=400, what="a night query", covered=True)

    def near_pose(self, pose: Pose):
        r = self.rng

        def make():
            u = r.normal(size=3)
            u[2] *= 0.3
            u /= np.linalg.norm(u)
            p = perturb(pose, 0.0, r.uniform(1.0, 4.0), r)
            return Pose.from_center(p.R, pose.center + u * r.uniform(0.1, 0.5))

        return self.try_view(make, tries=200, min_hit=0.4, what="an extra day photo", covered=True)


def plan_shots(town, spec, rng, ray_scene) -> list[Shot]:
    pl = Planner(town, spec, rng, ray_scene)
    shots: list[Shot] = []
    for i, (region, pose) in enumerate(pl.db_shots(), start=1):
        shots.append(Shot(f"db/{i:04d}.jpg", "db", pose, pl.camera("db", spec.db_size), region))
    seq_region = town.spec.sparse_street or "plaza"
    for i, pose in enumerate(pl.sequence_shots(spec.n_sequence), start=1):
        shots.append(Shot(f"sequences/seq01/{i:04d}.jpg", "sequence", pose, pl.camera("sequence", spec.db_size), seq_region))
    pl.cover = [(COVER_WINDOW, s.pose) for s in shots]
    sparse = town.spec.sparse_street
    for i, name in enumerate(night_query_names(spec), start=1):
        # about a quarter of the queries in the sparsely covered street (the paper's hard cases)
        region = sparse if sparse and i % 4 == 0 else None
        pose = pl.night_pose(region)
        reg = region or _nearest_region(town, pose.center)
        q = Shot(name, "night", pose, pl.camera("night", spec.night_size), reg)
        if i <= spec.n_paired:
            e = Shot(f"extra/day/{i:04d}.jpg", "extra", pl.near_pose(pose), pl.camera("extra", spec.db_size), reg, pair=q.name)
            q.pair = e.name
            shots.append(e)
        else:
            q.initial = perturb(pose, rng.uniform(0.3, 3.0), rng.uniform(1.0, 5.0), rng)
        shots.append(q)
    return shots


def _nearest_region(town, c):
    from .town import _region_of

    return _region_of(town, c[:2])
