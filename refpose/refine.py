"""Per-query iterative pose refinement by view synthesis (Sect. 3 of the paper).

Each iteration renders the mesh at the current pose, extracts features on the rendering, matches
them with the real image's features (extracted once per query), lifts the rendered keypoints to 3D
through the rendered depth, and estimates a new pose with LO-RANSAC + P3P and non-linear refinement
(pycolmap). A pose is accepted with more than ``min_effective_inliers`` effective inliers (at most one
inlier per ``cell_px`` × ``cell_px`` cell of the real image). After the loop one more rendering at the
final pose gives the verification matches that the figure draws."""

from __future__ import annotations

import copy
import time
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from .cameras import COLMAP_FROM_OPENCV, backproject, project, sample_inverse_depth
from .poses import Pose, pose_difference


@dataclass(frozen=True)
class RefineConf:
    features: str = "xfeat"            # refpose.features.CONFS
    renderer: str = "pyrender"         # refpose.render.BACKENDS
    num_iterations: int = 5
    min_effective_inliers: int = 10    # accepted with more than this many
    cell_px: int = 50
    ransac_max_error_px: float = 6.0
    min_matches: int = 6
    max_depth_jump: float = 0.03       # lift only where the 2×2 depth block varies less than this (relative)
    stop_position_m: float = 0.002     # stop when an iteration moves the camera less than this ...
    stop_rotation_deg: float = 0.02    # ... and rotates it less than this
    select: str = "best"               # the final pose: "best" (most effective inliers) or "last" iteration
    fallback_features: str | None = None  # a second configuration tried when the first fails (None: none)
    refine_focal_length: bool = False
    refine_extra_params: bool = False
    d2net_weights: str | None = None
    num_threads: int = 1

    @property
    def refines_intrinsics(self) -> bool:
        return self.refine_focal_length or self.refine_extra_params

    @classmethod
    def from_conf(cls, conf: dict | None) -> "RefineConf":
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in (conf or {}).items() if k in names})


# --- geometry ------------------------------------------------------------------------------------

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
    ans = pycolmap.estimate_and_refine_absolute_pose(np.asarray(points2D, np.float64), np.asarray(points3D, np.float64),
                                                     cam, est, ref)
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


# --- the loop ------------------------------------------------------------------------------------

@dataclass
class RefineResult:
    status: str                     # accepted | failed
    reason: str
    initial_pose: Pose
    pose: Pose                      # the accepted pose, or the initial one when failed
    iterations: list = field(default_factory=list)
    inliers: dict | None = None     # u, v (COLMAP pixels of the real image), X, Y, Z of the final inliers
    camera_params: list | None = None
    verification: dict | None = None
    seconds_real_features: float = 0.0
    selected_iteration: int | None = None  # the iteration whose pose is the final one
    renders: dict = field(default_factory=dict)  # 'initial' / 'final' -> rgb (for the figure)

    @property
    def nothing_rendered(self) -> bool:
        """The loop ended because the camera saw no surface of the mesh."""
        return bool(self.iterations) and self.iterations[-1]["rendered_fraction"] == 0

    def to_json(self, name: str) -> dict:
        out = {"query": name, "status": self.status, "reason": self.reason, "initial_pose": self.initial_pose.to_record(),
               "pose": self.pose.to_record(), "num_iterations": len(self.iterations), "selected_iteration": self.selected_iteration,
               "iterations": self.iterations,
               "seconds_real_features": round(self.seconds_real_features, 4)}
        if self.camera_params is not None:
            out["camera_params"] = self.camera_params
        if self.verification is not None:
            out["verification"] = {k: v for k, v in self.verification.items() if not isinstance(v, np.ndarray)}
        return out


class Refiner:
    """The per-job state reused across iterations and queries: renderer, extractor, matcher."""

    def __init__(self, renderer, extractor, matcher, conf: RefineConf = RefineConf()):
        self.renderer, self.extractor, self.matcher, self.conf = renderer, extractor, matcher, conf

    def _correspondences(self, real, camera, pose: Pose):
        """Render at ``pose``, extract, match with ``real``, lift. Returns (rgb, seconds, info, real
        keypoints, their 3D points, the matched rendered keypoints), keypoints in COLMAP pixels."""
        t0 = time.perf_counter()
        rgb, depth = self.renderer.render(camera, pose)
        t1 = time.perf_counter()
        valid = np.isfinite(depth)
        feats = self.extractor(rgb) if valid.any() else None
        if feats is not None and len(feats):  # keypoints on the background are of no use
            k = np.clip(np.round(feats.keypoints).astype(np.int64), 0, [depth.shape[1] - 1, depth.shape[0] - 1])
            feats = feats.subset(valid[k[:, 1], k[:, 0]])
        t2 = time.perf_counter()
        m = self.matcher(real, feats) if feats is not None else np.zeros((0, 2), np.int64)
        t3 = time.perf_counter()
        X, ok = (lift(feats.keypoints[m[:, 1]], depth, camera, pose, self.conf.max_depth_jump) if len(m)
                 else (np.zeros((0, 3)), np.zeros(0, bool)))
        info = {"rendered_fraction": float(valid.mean()), "keypoints_rendered": 0 if feats is None else len(feats),
                "matches": int(len(m)), "lifted": int(ok.sum())}
        p2 = real.keypoints[m[ok, 0]].astype(np.float64) + 0.5  # COLMAP pixel convention
        pr = feats.keypoints[m[ok, 1]].astype(np.float64) + 0.5 if len(m) else np.zeros((0, 2))
        return rgb, {"render": t1 - t0, "extract": t2 - t1, "match": t3 - t2}, info, p2, X[ok], pr

    def refine(self, image: np.ndarray, camera, initial_pose: Pose, log=print) -> RefineResult:
        c = self.conf
        if c.select not in ("best", "last"):
            raise ValueError(f"refine.select must be 'best' or 'last', got {c.select!r}")
        t = time.perf_counter()
        real = self.extractor(image)
        res = RefineResult("failed", "", initial_pose, initial_pose, seconds_real_features=time.perf_counter() - t)
        pose, cam = initial_pose, camera
        kept = None       # (pose, inlier 2D, inlier 3D, camera, record) of the iteration whose pose is kept
        kept_view = None  # the correspondences at the kept pose, where a later iteration rendered there
        for it in range(1, c.num_iterations + 1):
            t_it = time.perf_counter()
            view = self._correspondences(real, cam, pose)
            rgb, secs, info, p2, X, _ = view
            if it == 1:
                res.renders["initial"] = rgb
            if kept is not None and kept[4]["iteration"] == it - 1:  # this rendering is at the kept pose
                kept_view = (it - 1, view)
            rec = {"iteration": it, **info, "real_keypoints": len(real)}
            res.iterations.append(rec)
            if info["rendered_fraction"] == 0:
                res.reason = f"iteration {it}: nothing rendered at the current pose (the camera sees no surface of the mesh)"
                rec["seconds"] = _rounded(secs)
                break
            t_s = time.perf_counter()
            sol = solve_pose(p2, X, cam, c) if len(p2) >= max(4, c.min_matches) else None
            secs["solve"] = time.perf_counter() - t_s
            if sol is None:
                res.reason = (f"iteration {it}: too few lifted matches ({len(p2)})" if len(p2) < max(4, c.min_matches)
                              else f"iteration {it}: LO-RANSAC found no pose from {len(p2)} matches")
                rec["seconds"] = _rounded(secs)
                break
            new_pose, inl, cam_new = sol
            err = reprojection_errors(p2[inl], X[inl], cam_new, new_pose)
            dpos, drot = pose_difference(pose, new_pose)
            secs["total"] = time.perf_counter() - t_it
            rec.update(pose=new_pose.to_record(center=False), inliers=int(inl.sum()),
                       effective_inliers=effective_inliers(p2[inl], c.cell_px),
                       mean_reprojection_error_px=float(err.mean()) if len(err) else None,
                       change_position_m=dpos, change_rotation_deg=drot, seconds=_rounded(secs))
            log(f"[refine]   iteration {it}: {info['matches']} matches, {rec['inliers']} inliers "
                f"({rec['effective_inliers']} effective), moved {dpos:.3f} m / {drot:.3f} deg, {secs['total']:.2f} s")
            # "best": a later iteration replaces the kept one unless it has fewer effective inliers (an
            # iteration that loses matches and jumps away from a converged pose does not get the last word)
            if kept is None or c.select == "last" or rec["effective_inliers"] >= kept[4]["effective_inliers"]:
                kept = (new_pose, p2[inl], X[inl], cam_new, rec)
            pose, cam = new_pose, (cam_new if c.refines_intrinsics else cam)
            if dpos < c.stop_position_m and drot < c.stop_rotation_deg:
                break
        if kept is not None and not res.reason:
            new_pose, uv, X, cam_new, rec = kept
            res.selected_iteration = rec["iteration"]
            if rec["effective_inliers"] > c.min_effective_inliers:
                res.status, res.pose = "accepted", new_pose
                res.reason = (f"{rec['effective_inliers']} effective inliers (> {c.min_effective_inliers}) "
                              f"at iteration {rec['iteration']} of {len(res.iterations)}")
                res.inliers = {"u": uv[:, 0], "v": uv[:, 1], "X": X[:, 0], "Y": X[:, 1], "Z": X[:, 2]}
                if c.refines_intrinsics:
                    res.camera_params = np.asarray(cam_new.params).tolist()
                # the verification needs the rendering at the kept pose: made already when a later
                # iteration started from it, rendered once more otherwise
                view = kept_view[1] if kept_view and kept_view[0] == rec["iteration"] else None
                res.verification = self.verify(real, cam_new if c.refines_intrinsics else camera, res.pose, view)
                res.renders["final"] = res.verification.pop("rgb")
            else:
                res.reason = f"{rec['effective_inliers']} effective inliers (needs > {c.min_effective_inliers})"
        return res

    def verify(self, real, camera, pose: Pose, view=None) -> dict:
        """Matches between the real image and the rendering at ``pose``: their 2D offsets (real minus
        rendered, pixels) show what is left of a pose error — random directions when it is right, a
        coherent direction where it is off. ``view``: the correspondences at ``pose`` if already made."""
        rgb, _, info, p2, _, pr = view if view is not None else self._correspondences(real, camera, pose)
        off = p2 - pr
        close = np.linalg.norm(off, axis=1) <= self.conf.ransac_max_error_px
        d = off[close]
        return {"rgb": rgb, "real": p2[close], "rendered": pr[close], **info, "consistent": int(close.sum()),
                "median_offset_px": float(np.median(np.linalg.norm(d, axis=1))) if len(d) else None,
                "mean_offset_px": d.mean(0).tolist() if len(d) else None}


def _rounded(seconds: dict) -> dict:
    return {k: round(v, 4) for k, v in seconds.items()}


def conf_dict(conf: RefineConf) -> dict:
    return asdict(conf)


# --- one query's job -----------------------------------------------------------------------------

INLIER_COLUMNS = ("u", "v", "X", "Y", "Z")


def run_query(name: str, image_path, camera, initial_pose: Pose | None, mesh_path, conf: RefineConf,
              refiner: "Refiner | None" = None, log=print):
    """Refine one query; never raises for bad input of this query (missing or unreadable image, no
    initial pose, a mesh that does not load, nothing rendered): the result then has status 'failed'
    and a reason. Returns (json dict, inliers table (pandas), figure RGB)."""
    import traceback

    import pandas as pd

    from .figures import refinement_figure
    from .io import read_image

    empty = pd.DataFrame({c: np.zeros(0) for c in INLIER_COLUMNS})
    base = {"query": name, "features": conf.features, "renderer": conf.renderer, "settings": conf_dict(conf)}

    def failed(reason, pose=None, real=None):
        log(f"[refine] {name}: failed: {reason}")
        out = {**base, "status": "failed", "reason": reason, "iterations": [], "num_iterations": 0}
        if pose is not None:
            out["initial_pose"] = out["pose"] = pose.to_record()
        fig = refinement_figure(real if real is not None else np.zeros((camera.height, camera.width, 3), np.uint8),
                                None, None, None, None, f"{name} FAILED: {reason}"[:90])
        return out, empty, fig

    if initial_pose is None:
        return failed("no initial pose (neither given in initial_poses.txt nor from a registered day photo; "
                      "see initial_report.json)")
    try:
        real = read_image(image_path)
    except Exception as e:  # missing or unreadable: this query only
        return failed(f"query image {image_path}: {e}", initial_pose)
    if (real.shape[1], real.shape[0]) != (camera.width, camera.height):
        return failed(f"query image {image_path} is {real.shape[1]}x{real.shape[0]} but its intrinsics say "
                      f"{camera.width}x{camera.height}", initial_pose, real)
    if refiner is None:
        from .render import make_renderer

        try:
            renderer = make_renderer(conf.renderer, mesh_path)
        except Exception as e:
            return failed(f"mesh {mesh_path} could not be used: {e}", initial_pose, real)
        refiner = Refiner(renderer, *_features(conf.features, conf), conf)  # a configuration error stops the job
    attempts = []
    try:
        res = refiner.refine(real, camera, initial_pose, log=log)
        if res.status == "failed" and conf.fallback_features and not res.nothing_rendered:
            attempts.append({"features": conf.features, "status": res.status, "reason": res.reason,
                             "iterations": res.iterations})
            log(f"[refine] {name}: {conf.features} failed ({res.reason}); trying {conf.fallback_features}")
            fallback = Refiner(refiner.renderer, *_features(conf.fallback_features, conf), conf)
            res = fallback.refine(real, camera, initial_pose, log=log)
            base["features"] = conf.fallback_features
    except Exception as e:
        traceback.print_exc()
        return failed(f"error during refinement: {type(e).__name__}: {e}", initial_pose, real)
    out = {**base, **res.to_json(name), "attempts": attempts}
    log(f"[refine] {name}: {res.status}: {res.reason}")
    table = pd.DataFrame(res.inliers) if res.inliers is not None else empty
    v = res.verification or {}
    fig = refinement_figure(real, res.renders.get("initial"), res.renders.get("final"), v.get("real"), v.get("rendered"),
                            f"{name} {res.status} ({base['features']})")
    return out, table, fig


def _features(name: str, conf: RefineConf):
    from . import features

    return features.make(name, weights=conf.d2net_weights if name == "d2net" else None)


def make_refiner(mesh_path, conf: RefineConf) -> Refiner:
    from .render import make_renderer

    return Refiner(make_renderer(conf.renderer, mesh_path), *_features(conf.features, conf), conf)


def collect(json_paths) -> tuple[dict, dict]:
    """The refined pose of every query from its refine/<query>.json (the initial pose where it failed)
    and a summary: status, reason, iterations and seconds per query."""
    import json
    from pathlib import Path

    poses, queries = {}, {}
    for p in json_paths:
        r = json.loads(Path(p).read_text())
        q = r["query"]
        if r.get("pose"):
            poses[q] = Pose.from_record(r["pose"])
        its = r.get("iterations", [])
        sel = r.get("selected_iteration")
        totals = [i["seconds"]["total"] for i in its if "total" in i.get("seconds", {})]
        queries[q] = {"status": r["status"], "reason": r["reason"], "initial_source": r.get("initial_source"),
                      "initial_pose": r.get("initial_pose"), "pose": r.get("pose"), "iterations": len(its),
                      "selected_iteration": sel,
                      "effective_inliers": its[sel - 1 if sel else -1].get("effective_inliers") if its else None,
                      "seconds_per_iteration": float(np.median(totals)) if totals else None}
    n_acc = sum(s["status"] == "accepted" for s in queries.values())
    summary = {"n_queries": len(queries), "accepted": n_acc, "failed": len(queries) - n_acc,
               "kept_initial": sum(s["status"] != "accepted" and s["pose"] is not None for s in queries.values()),
               "without_pose": sum(s["pose"] is None for s in queries.values()), "queries": queries}
    return poses, summary
