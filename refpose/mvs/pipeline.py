"""The MVS steps as the rules call them: depth maps of every view, fusion, meshing.

Each step takes the ``mvs`` settings of its own (:data:`STEP_CONFS`, from which rules/common.smk passes
each rule only its step's keys, so that a meshing change does not recompute depth maps) and a thread
count, the job's ``threads``."""

from __future__ import annotations

import contextlib
import json
import logging
import time
from pathlib import Path

import numpy as np
import pycolmap

from .. import io
from ..errors import InputError, RefposeError
from ..names import to_wildcard
from . import depth as dp
from . import fusion as fu
from . import mesh as me
from . import workspace as ws
from .conf import STEP_CONFS, BackendConf, WorkspaceConf, step_confs, step_keys  # noqa: F401  (re-exported)

log = logging.getLogger(__name__)


def backend(b: str) -> str:
    """``mvs.backend`` resolved: ``auto`` is COLMAP's PatchMatch where pycolmap has CUDA, else ``cpu``."""
    if b == "auto":
        return "colmap" if pycolmap.has_cuda else "cpu"
    if b == "colmap" and not pycolmap.has_cuda:
        raise InputError(
            "mvs.backend is 'colmap' but this pycolmap has no CUDA (COLMAP's PatchMatch stereo needs it); use 'cpu' or 'auto'",
            "config.yaml",
        )
    return b


def _map_file(folder: Path, name: str) -> Path:
    """The depth map of view ``name`` in ``folder`` (``depth/``, ``depth/photometric/``, ...)."""
    return folder / (to_wildcard(name) + ".npz")


def run_depth(extended: Path, images: Path, out: Path, conf: dict | None = None, threads: int = 1) -> dict:
    """Undistort the registered day images of the extended model into ``out`` (a COLMAP workspace) and
    compute a depth map per view (``out/depth/<name>.npz``), ``threads`` views at once; return the report."""
    t0 = time.perf_counter()
    bconf, wconf, sconf = step_confs("depth", conf)
    rec = pycolmap.Reconstruction(str(extended))
    names = sorted(im.name for im in rec.images.values() if im.has_pose)
    if not names:
        raise InputError("the extended model has no registered images", extended)
    b = backend(bconf.backend)
    log.info(f"undistorting {len(names)} views (at most {wconf.max_image_size} px), backend {b}")
    ws.undistort(extended, images, out, names, wconf.max_image_size, threads)
    report = {"backend": b, "views": len(names), "skipped": {}, "seconds_per_view": {}}
    if b == "colmap":  # pragma: no cover - needs CUDA
        opts = pycolmap.PatchMatchOptions()
        opts.geom_consistency = True
        pycolmap.patch_match_stereo(str(out), options=opts)
        report["seconds"] = round(time.perf_counter() - t0, 1)
        return report
    views, urec = ws.load_views(out)
    ws.select_sources(urec, views, n=wconf.num_sources, near=wconf.near_sources, coverage=wconf.source_coverage)
    dirs = ws.dominant_directions(urec, views) if sconf.plane_families else None
    if dirs is not None:
        log.info(f"plane directions (world): {np.round(dirs, 3).tolist()}")
    ws.depth_ranges(urec, views, directions=dirs, min_plane_distance=wconf.min_plane_distance)
    report["plane_directions"] = None if dirs is None else np.round(dirs, 4).tolist()
    (out / "depth").mkdir(exist_ok=True)
    todo = []
    for name in sorted(views):
        why = skip_reason(views[name])
        if why:
            report["skipped"][name] = why
            log.info(f"{name}: skipped ({why})")
        else:
            todo.append(name)
    # pass 0 (the plane sweep) writes depth/photometric/; propagation pass p reads pass p − 1's maps and
    # writes depth/propagated_<p>/, the last pass depth/ (the maps fusion reads)
    n_prop = sconf.propagation_passes if sconf.propagation else 0
    folders = [out / "depth" / "photometric"] + [out / "depth" / f"propagated_{p}" for p in range(1, n_prop)] + [out / "depth"]
    for d in folders:
        d.mkdir(parents=True, exist_ok=True)
    for p in range(n_prop + 1):
        label = "photometric" if p == 0 else ("propagated" if n_prop == 1 else f"propagated (pass {p}/{n_prop})")
        key = "propagation" if p <= 1 else f"propagation_pass_{p}"
        if p == 0:  # the sweep's maps are final too when no propagation follows
            into = [folders[0]] if n_prop else [folders[0], folders[-1]]
        else:
            into = [folders[p]]
        fn = _depth_job if p == 0 else _propagate_job
        jobs = [(views[n], [views[s] for s in views[n].sources], out, folders[p - 1] if p else None, into, sconf) for n in todo]
        log.info(f"{label} depth maps of {len(todo)} views")
        for i, (name, frac, dt, extra) in enumerate(_map(fn, jobs, threads), 1):
            report["seconds_per_view"][name] = round(report["seconds_per_view"].get(name, 0.0) + dt, 2)
            if extra:
                report.setdefault(key, {})[name] = extra
            log.info(
                f"{label} {i}/{len(todo)} {name}: {frac:.0%} of pixels, {dt:.1f} s"
                + (f" (own {extra['own']} px, from other views {extra['views']}, from planes {extra['planes']})" if extra else "")
            )
    report["seconds"] = round(time.perf_counter() - t0, 1)
    if len(report["skipped"]) == len(views):
        raise RefposeError(f"no view has a depth map: {next(iter(report['skipped'].values()))}")
    return report


def _map(fn, jobs, workers: int):
    """``fn`` over ``jobs``, in order, in ``workers`` processes (NumPy's element-wise work is
    single-threaded), each with single-threaded OpenCV and BLAS: ``workers`` threads in all. (Forked
    workers that keep OpenBLAS's threads fuse 3 times slower on 2 cores than one process does: 1.95
    against 0.64 s per view with one BLAS thread each, synthtown, docs/mvs.md.)"""
    if workers == 1:
        with _opencv_threads(1):
            yield from map(fn, jobs)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"), initializer=_single_threaded) as pool:
        yield from pool.map(fn, jobs)


def _single_threaded():
    import cv2
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(1)
    threadpool_limits(1)  # BLAS (NumPy's matrix products): the worker's whole life


@contextlib.contextmanager
def _opencv_threads(n: int):
    """OpenCV on ``n`` threads inside the block (its default is all cores), as before after it."""
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(n)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


def _save_depth(path: Path, v, D: np.ndarray) -> None:
    with io.atomic_path(path) as tmp:
        np.savez_compressed(
            tmp,
            depth=D.astype(np.float32),
            K=v.K,
            R=v.R,
            t=v.t,
            families=len(v.families),
            sources=np.array(v.sources),
            depth_range=np.array(v.depth_range),
        )


def _depth_job(job):
    """The plane-sweep depth map of one view, saved into each folder of ``into``: (name, valid
    fraction, seconds, None)."""
    v, sources, out, _, into, sconf = job
    t = time.perf_counter()
    D, _ = dp.depth_map(v, ws.read_gray(out, v.name), [(s, ws.read_gray(out, s.name)) for s in sources], sconf)
    for d in into:
        _save_depth(_map_file(d, v.name), v, D)
    return v.name, float(np.isfinite(D).mean()), time.perf_counter() - t, None


def _propagate_job(job):
    """One propagation pass over one view (:func:`refpose.mvs.depth.propagate`) from the previous
    pass's maps (folder ``prev``) of it and its sources, saved into ``into``: (name, valid fraction,
    seconds, pixels each kind of hypothesis won)."""
    v, sources, out, prev, into, sconf = job
    t = time.perf_counter()
    own = np.load(_map_file(prev, v.name))["depth"]
    nb = [(s, np.load(_map_file(prev, s.name))["depth"]) for s in sources if _map_file(prev, s.name).exists()]
    D, won = dp.propagate(v, ws.read_gray(out, v.name), [(s, ws.read_gray(out, s.name)) for s in sources], own, nb, sconf)
    for d in into:
        _save_depth(_map_file(d, v.name), v, D)
    return v.name, float(np.isfinite(D).mean()), time.perf_counter() - t, won


def run_fusion(work: Path, out_ply: Path, conf: dict | None = None, threads: int = 1) -> dict:
    """Fuse the depth maps of ``work`` into ``out_ply`` (coloured, with normals), ``threads`` views at
    once; return the report."""
    import open3d as o3d

    t0 = time.perf_counter()
    bconf, fconf, pconf = step_confs("fuse", conf)
    if backend(bconf.backend) == "colmap":  # pragma: no cover - needs CUDA
        opts = pycolmap.StereoFusionOptions()
        opts.num_threads = threads
        pycolmap.stereo_fusion(str(out_ply), str(work), options=opts, output_type="PLY")
        pcd = o3d.io.read_point_cloud(str(out_ply))
        return {"points": len(pcd.points), "seconds": round(time.perf_counter() - t0, 1)}
    views, sparse_rec = ws.load_views(work)
    # the views that may confirm a depth: more than the stereo sources (any view that sees the surface can)
    ws.select_sources(sparse_rec, views, n=fconf.neighbours)
    depth = load_depth_maps(work / "depth", views)
    if not depth:
        raise RefposeError(f"no depth maps in {work / 'depth'}")
    pcd, n_raw, per_view = fuse_all(views, depth, lambda n: ws.read_rgb(work, n), fconf, threads)
    # the scene's extent from the sparse model: a few far-away outliers would coarsen Poisson's grid
    sparse = np.array([p.xyz for p in sparse_rec.points3D.values()])
    if len(sparse) >= 100:
        lo, hi = np.percentile(sparse, 0.5, axis=0), np.percentile(sparse, 99.5, axis=0)
        pad = 0.1 * (hi - lo) + 1.0
        box = o3d.geometry.AxisAlignedBoundingBox(lo - pad, hi + pad)
        before = len(pcd.points)
        pcd = pcd.crop(box)
        log.info(f"cropped to the sparse model's extent: {before - len(pcd.points)} of {before} points outside")
    n_fused = len(pcd.points)
    plane_report = None
    if pconf.plane_fill:
        pcd, plane_report = _fill_planes(
            pcd, views, depth, pconf, fconf.voxel, lambda n: ws.read_gray(work, n), lambda n: ws.read_rgb(work, n)
        )
    with io.atomic_path(out_ply) as tmp:
        o3d.io.write_point_cloud(str(tmp), pcd)
    report = {
        "consistent_points": n_raw,
        "fused_points": n_fused,
        "points": len(pcd.points),
        "plane_fill": plane_report,
        "voxel_m": fconf.voxel,
        "points_per_view": per_view,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    log.info(f"fused cloud: {n_raw} consistent points, {len(pcd.points)} after {fconf.voxel} m voxels")
    return report


def _fill_planes(pcd, views: dict, depth: dict, pconf, cell: float, read_gray=None, read_rgb=None):
    """(the cloud with the planar fill's points added, the fill's report): refpose.mvs.planes on the
    dominant orientations of the fused points and the views' image y axes."""
    import open3d as o3d

    from .planes import fill_planes

    P, N, C = (np.asarray(a) for a in (pcd.points, pcd.normals, pcd.colors))
    rng = np.random.default_rng(0)  # the orientations from a fixed sample: the local PCA of every point would take minutes
    sample = P[rng.choice(len(P), min(len(P), 200_000), replace=False)]
    dirs = ws.plane_directions(sample, np.array([views[n].R[1] for n in depth]), pconf.plane_max_facades)
    Xa, Na, Ca, report = fill_planes(P, N, C, views, depth, dirs, pconf, cell, read_gray, read_rgb)
    report["directions"] = [[round(float(x), 4) for x in d] for d in dirs]
    log.info(f"plane fill: {len(Xa)} points added to {len(P)} on {len(report['planes'])} planes")
    if not len(Xa):
        return pcd, report
    out = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate([P, Xa])))
    out.normals = o3d.utility.Vector3dVector(np.concatenate([N, Na]))
    out.colors = o3d.utility.Vector3dVector(np.concatenate([C, Ca]))
    return out, report


def load_depth_maps(folder: Path, views: dict) -> dict:
    """{name: depth map} of the views that have one in ``folder``; each view's confirming views
    (``sources``, set by the caller) gain the stereo sources its map was computed with: the nearest
    views and those chosen for coverage, which a covisibility ranking can pass over, are often the only
    other views of the edge of the image."""
    depth = {}
    for name, v in views.items():
        f = _map_file(folder, name)
        if f.exists():
            with np.load(f) as z:
                depth[name] = z["depth"]
                stereo = [str(x) for x in z["sources"]] if "sources" in z.files else []
            v.sources = list(dict.fromkeys(list(v.sources) + [x for x in stereo if x in views and x != name]))
    return depth


def skip_reason(v) -> str | None:
    """Why a view gets no depth map, or None."""
    if not v.sources:
        return "no source view shares enough sparse points with it"
    if v.depth_range is None:
        return "too few sparse points to bound its depth range"
    return None


_FUSING = (
    None  # (views, {name: (view, depth map)}, read_rgb, FusionConf, normal maps) of fuse_all, which its forked workers inherit
)


def _fuse_job(name: str):
    views, others, read_rgb, fconf, normals = _FUSING
    return fu.fuse_view(views[name], others[name][1], read_rgb(name), others, fconf, normals)


def fuse_all(views: dict, depth: dict, read_rgb, fconf: fu.FusionConf, threads: int = 1):
    """(voxel-filtered Open3D cloud, consistent points before the voxel filter, points per view) of the
    depth maps ``depth`` ({name: H×W}), ``threads`` views at once (in forked worker processes: the same
    cloud for any number, but for the float32 rounding of the normal maps that other views' fusion cached);
    RefposeError when no depth is confirmed."""
    import open3d as o3d

    global _FUSING
    pts, cols, nrms = [], [], []
    others = {n: (views[n], d) for n, d in depth.items()}
    # the views' normal maps, computed once (in each worker) when the grazing gain needs them (float32: 2.4 MB per 512 × 384 view)
    normals = {}
    per_view = {}
    names = sorted(depth)
    _FUSING = (views, others, read_rgb, fconf, normals)
    try:
        for i, (name, (p, c, n)) in enumerate(zip(names, _map(_fuse_job, names, threads)), 1):
            ok = np.isfinite(n).all(axis=1)
            pts.append(p[ok]), cols.append(c[ok]), nrms.append(n[ok])
            per_view[name] = int(ok.sum())
            if i % 10 == 0 or i == len(depth):
                log.info(f"fused {i}/{len(depth)} views, {sum(len(x) for x in pts)} consistent points")
    finally:
        _FUSING = None
    P = np.concatenate(pts) if pts else np.zeros((0, 3))
    if len(P) == 0:
        raise RefposeError(
            "the fused point cloud is empty: no depth is confirmed by enough source views "
            f"(mvs.min_consistent={fconf.min_consistent}); too few overlapping views?"
        )
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    pcd.colors = o3d.utility.Vector3dVector(np.concatenate(cols))
    pcd.normals = o3d.utility.Vector3dVector(np.concatenate(nrms))
    n_raw = len(pcd.points)
    pcd = pcd.voxel_down_sample(fconf.voxel)
    nn = np.asarray(pcd.normals)
    pcd.normals = o3d.utility.Vector3dVector(nn / np.maximum(np.linalg.norm(nn, axis=1, keepdims=True), 1e-12))
    return pcd, n_raw, per_view


def run_mesh(fused_ply: Path, out_ply: Path, conf: dict | None = None, reports: list[Path] = (), threads: int = 1) -> dict:
    """The trimmed Poisson mesh of the fused cloud into ``out_ply``, on ``threads`` threads; return its
    stats, with the seconds of the steps whose ``reports`` are given."""
    import open3d as o3d

    t0 = time.perf_counter()
    (mconf,) = step_confs("mesh", conf)
    pcd = o3d.io.read_point_cloud(str(fused_ply))
    if len(pcd.points) == 0:
        raise InputError("the fused point cloud is empty", fused_ply)
    log.info(f"screened Poisson (depth {mconf.poisson_depth}) on {len(pcd.points)} points")
    mesh, stats = me.poisson_mesh(pcd, mconf, threads)
    # a mesh that cannot serve is this rule's error, not each query's: checked before and after writing
    me.check_mesh_content(mesh, out_ply)
    with io.atomic_path(out_ply) as tmp:
        if not o3d.io.write_triangle_mesh(str(tmp), mesh):
            raise RefposeError(f"{out_ply}: Open3D could not write the mesh (disk full?)")
        me.check_mesh(tmp, shown_as=out_ply)
    stats["fused_points"] = len(pcd.points)
    stats["seconds"] = {"mesh": round(time.perf_counter() - t0, 1)}
    for r in reports:
        d = json.loads(Path(r).read_text())
        stats["seconds"][Path(r).stem] = d.get("seconds")
    log.info(f"mesh: {stats['vertices']} vertices, {stats['faces']} faces")
    return stats
