"""Scaling benchmark (``make bench-scale``): per-query refinement time and peak memory as the scene grows,
with and without mesh tiles (refine.tiles; docs/scaling.md).

The dataset's mesh (decimated to ``--faces`` so that the 16x case fits a few GB) is replicated 1x, 4x and
16x: translated copies on a 1 x 1, 2 x 2 and 4 x 4 grid over the mesh's two widest axes, each copy
displaced by the mesh's extent (copies touch), the original inside the grid (offsets -k/2 .. k/2-1).
With ``--gap-m`` the copies stand that far apart (beyond the far plane: each view sees what it sees at
1x, and what is left of the growth is the tiles' own overhead). Each replica is cut into tiles (refpose.render.tiles),
with their coarser levels of detail. Every case (replica x whole mesh or tiles, with ``--far-m`` also tiles
with that far limit, with ``--lod-px`` also tiles at levels of detail) runs in its own process, as a refinement job would: it
loads the mesh (or the tiles the first view reaches), then refines the first ``--queries`` queries with
an initial pose. Reported per case: seconds to create the renderer, median seconds per query, the job's
seconds for one query (load + one query: what a one-query job costs), peak RSS, faces loaded, and the
renderer's median seconds per query at fixed poses (each query's initial pose and REPLAY_STEPS poses
around it, the same in every case: the refinement itself takes other paths where it sees the copies).
With ``data/<dataset>/ground_truth/``, each case's accepted poses are also compared with the true ones
(the copies are translations around the original, which stays in place): the copies are not in the real
images, so at 4x and 16x an exact rendering shows the queries more than they saw, and an approximation
(far limit, levels of detail) is judged by the truth rather than by the exact rendering alone.

    python -m refpose.bench_scale --dataset synthtown [--faces 500000] [--queries 3] [--out benchmarks/scale_bench.json]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .log import logging_to
from .scale import ScaleConf

log = logging.getLogger("refpose.bench_scale")  # not __name__: "__main__" under python -m

SCALES = (1, 4, 16)
RATIO_KEYS = (  # the times and memory each case reports as ratios to the 1x cases
    "seconds_per_query",
    "seconds_per_iteration",
    "seconds_job_one_query",
    "seconds_render_per_query",
    "cpu_seconds_per_query",
    "cpu_seconds_render_per_query",
    "peak_rss_gb",
)
REPLAY_STEPS = 4  # renderings per query at fixed poses beside the initial one (0.1 m and 0.2 degrees apart, growing)


def replicate(mesh: str, k: int, out: Path, gap_m: float = 0.0) -> str:
    """``mesh`` copied on a k x k grid into ``out`` (kept when it exists): translated copies, each the
    mesh's extent plus ``gap_m`` from the next (0: touching)."""
    from . import io
    from .render import load_mesh
    from .render.tiles import grid_axes

    if out.exists():
        return str(out)
    V, F, C = load_mesh(mesh)
    a, b = grid_axes(V)
    ext = V.max(0) - V.min(0)
    Vs, Fs, Cs = [], [], []
    for n, (i, j) in enumerate((i, j) for i in range(k) for j in range(k)):
        shift = np.zeros(3)
        shift[a], shift[b] = (i - k // 2) * (ext[a] + gap_m), (j - k // 2) * (ext[b] + gap_m)
        Vs.append(V + shift)
        Fs.append(F + n * len(V))
        Cs.append(C)
    out.parent.mkdir(parents=True, exist_ok=True)
    io.write_mesh(out, np.concatenate(Vs), np.concatenate(Fs), np.concatenate(Cs))
    return str(out)


def _peak_rss_kb(r) -> float:
    """This process's peak resident memory (kB): /proc's VmHWM where there is one. getrusage's ru_maxrss
    survives exec on Linux, so a case started by a parent that had cut a 16x mesh would report the
    parent's peak."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1])
    except OSError:
        pass
    return float(r.ru_maxrss)


def _max_pose_difference(a: dict, b: dict) -> list[float] | None:
    """[metres, degrees]: the largest position and rotation differences between two cases' poses of the
    same queries (None: no query in common)."""
    from .poses import Pose, pose_difference

    diffs = [
        pose_difference(Pose.from_record(a["poses"][q]["pose"]), Pose.from_record(b["poses"][q]["pose"]))
        for q in a["poses"]
        if q in b["poses"]
    ]
    return [max(d[0] for d in diffs), max(d[1] for d in diffs)] if diffs else None


def truth_errors(row: dict, truth: dict) -> dict:
    """The accepted poses of a case against the true ones: the median and the largest position (m) and
    rotation (degrees) errors, and how many were accepted."""
    from .gt.common import errors
    from .poses import Pose

    est = {q: Pose.from_record(p["pose"]) for q, p in row["poses"].items() if p["status"] == "accepted"}
    e = np.array(list(errors(est, truth, est).values())).reshape(-1, 2)
    out = {"accepted": len(e), "of": len(row["poses"])}
    if len(e):
        out |= {"median": np.median(e, 0).tolist(), "max": e.max(0).tolist()}
    return out


def run_case(case: dict) -> dict:
    """One case, in this process."""
    import torch

    from . import io
    from .refine import RefineConf, make_refiner

    torch.set_num_threads(case["threads"])
    data, results = Path(case["data"]), Path(case["results"])
    cams = io.read_cameras(data / "queries_with_intrinsics.txt")
    init = io.read_poses(results / "initial_poses.txt")
    names = [q for q in cams if q in init][: case["queries"]]
    conf = RefineConf(features=case["features"], renderer=case["renderer"], num_iterations=case["iterations"])
    tiles = case.get("tiles")
    t0 = time.perf_counter()
    refiner = make_refiner(case["tiles_dir"] if tiles else case["mesh"], conf, tiles=tiles)
    if tiles:  # the tiles of the first view, as a job's first rendering loads them
        refiner.renderer.render(cams[names[0]], init[names[0]])
    setup = time.perf_counter() - t0
    per_query, cpu_query, iterations, poses, faces, reloads = [], [], [], {}, [], []
    for q in names:
        img = io.read_image(data / "images" / q)
        t, c = time.perf_counter(), time.process_time()
        res = refiner.refine(img, cams[q], init[q])
        per_query.append(time.perf_counter() - t)
        cpu_query.append(time.process_time() - c)
        iterations.append(len(res.iterations))
        poses[q] = {"status": res.status, "pose": res.pose.to_record(center=False)}
        if tiles:
            faces.append(refiner.renderer.faces)
            reloads.append(refiner.renderer.reloads)
    # the renderer alone at the same poses in every case: each query's initial pose and REPLAY_STEPS poses
    # around it, query after query (the refinement's own poses differ between cases: the copies are seen)
    from .poses import perturb

    rng = np.random.default_rng(0)
    render, cpu_render = [], []
    for q in names:
        t, c = time.perf_counter(), time.process_time()
        for pose in [init[q]] + [perturb(init[q], 0.1 * k, 0.2 * k, rng) for k in range(1, REPLAY_STEPS + 1)]:
            refiner.renderer.render(cams[q], pose)
        render.append(time.perf_counter() - t)
        cpu_render.append(time.process_time() - c)
    r = resource.getrusage(resource.RUSAGE_SELF)
    return {
        **{k: case[k] for k in ("scale", "label", "renderer", "features")},
        "mesh_faces": case["mesh_faces"],
        "faces_loaded": int(np.max(faces)) if faces else case["mesh_faces"],
        "tile_reloads": reloads[-1] if reloads else None,
        "queries": len(names),
        "seconds_setup": setup,
        "seconds_per_query": float(np.median(per_query)),
        "seconds_job_one_query": setup + per_query[0],
        # the refinement's path differs between cases (an early stop): per iteration too
        "iterations_per_query": float(np.mean(iterations)),
        "seconds_per_iteration": float(np.median(np.divide(per_query, np.maximum(iterations, 1)))),
        "seconds_render_per_query": float(np.median(render)),
        # CPU time (all the process's threads): less moved than wall time by a shared host's steal
        "cpu_seconds_per_query": float(np.median(cpu_query)),
        "cpu_seconds_render_per_query": float(np.median(cpu_render)),
        "cpu_seconds_process": r.ru_utime + r.ru_stime,
        "peak_rss_gb": _peak_rss_kb(r) / 1024**2,
        "poses": poses,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", default="synthtown")
    ap.add_argument("--data", help="the dataset's folder (default data/<dataset>)")
    ap.add_argument("--results", help="its results folder, with mesh/mesh.ply and initial_poses.txt (default results/<dataset>)")
    ap.add_argument("--faces", type=int, default=500_000, help="the mesh decimated to this many faces first (0: as it is)")
    ap.add_argument("--queries", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--features", default="xfeat")
    ap.add_argument("--renderer", default="pyrender")
    ap.add_argument("--tile-size-m", type=float, default=20.0)
    ap.add_argument("--far-m", type=float, default=None, help="also run tiles with this far limit (refine.tile_far_m)")
    ap.add_argument(
        "--lod-px", type=float, nargs="*", default=[], help="also run tiles at levels of detail with these refine.tile_lod_px"
    )
    ap.add_argument("--lod-voxel-m", type=float, default=ScaleConf.tile_lod_voxel_m, help="the finest coarser level's voxel")
    ap.add_argument("--lod-levels", type=int, default=ScaleConf.tile_lod_levels)
    ap.add_argument("--gap-m", type=float, default=0.0, help="space between the copies (0: touching)")
    ap.add_argument("--scales", type=int, nargs="+", default=list(SCALES), help="replicas: squares of 1, 2, 4, ...")
    ap.add_argument("--rounds", type=int, default=1, help="run every case this many times, interleaved; medians reported")
    ap.add_argument("--only", nargs="+", help="run only the cases with these labels (e.g. 'whole mesh' 'tiles, occlusion')")
    ap.add_argument("--work", default="benchmarks/bench_meshes", help="where the replicated meshes and their tiles go")
    ap.add_argument("--out", default="benchmarks/scale_bench.json")
    ap.add_argument("--case", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.case:  # child process: one case; its last line on stdout is the result
        print(json.dumps(run_case(json.loads(a.case))))
        return 0
    with logging_to(sys.stderr):
        return bench(a)


def variants(a: argparse.Namespace) -> list[tuple[str, dict | None]]:
    """[(label, TileSettings keywords or None for the whole mesh)] of the cases the arguments ask for.
    "tiles": those in the view (frustum culling alone); "occlusion": of those, the ones not hidden."""
    out = [
        ("whole mesh", None),
        ("tiles", ScaleConf(tiles=True, tile_occlusion=False).tile_settings()),
        ("tiles, occlusion", ScaleConf(tiles=True).tile_settings()),
    ]
    if a.far_m is not None:
        out.append((f"tiles, far {a.far_m:g} m", ScaleConf(tiles=True, tile_far_m=a.far_m, tile_occlusion=False).tile_settings()))
        out.append((f"tiles, occlusion, far {a.far_m:g} m", ScaleConf(tiles=True, tile_far_m=a.far_m).tile_settings()))
    for px in a.lod_px:
        out.append((f"tiles, LOD {px:g} px", ScaleConf(tiles=True, tile_lod_px=px, tile_occlusion=False).tile_settings()))
        out.append((f"tiles, occlusion, LOD {px:g} px", ScaleConf(tiles=True, tile_lod_px=px).tile_settings()))
    return out


def exact_of(label: str) -> str:
    """The label of the exact case that a case of ``variants`` approximates (itself when it is exact):
    the far limit and the levels of detail are the suffixes ``, far ...`` and ``, LOD ...``."""
    for approx in (", far ", ", LOD "):
        label = label.split(approx)[0]
    return label


def _ratios(rounds: list[dict], ref_rounds: list[dict], key: str) -> list[float]:
    """``key`` of each round over the same round's ``key`` of the reference case."""
    ref = {r["round"]: r[key] for r in ref_rounds}
    return [r[key] / ref[r["round"]] for r in rounds if r["round"] in ref and ref[r["round"]]]


def _run(case: dict) -> dict | None:
    """One case in its own process, as a refinement job would run (None: it failed; the log says why)."""
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "refpose.bench_scale", "--case", json.dumps(case)], capture_output=True, text=True)
    if p.returncode != 0:
        log.error(f"x{case['scale']} {case['label']}: failed\n{p.stderr[-2000:]}")
        return None
    row = json.loads(p.stdout.strip().splitlines()[-1])
    row["seconds_process"] = time.perf_counter() - t
    return row


def _pooled(rounds: list[dict]) -> dict:
    """A case's rounds as one row: the median of each time and of the peak memory, the first round's
    poses (and whether every round gave the same), and each round's times under ``rounds``."""
    row = dict(rounds[0])
    timed = [k for k in row if k.startswith(("seconds_", "cpu_seconds_")) or k == "peak_rss_gb"]
    for k in timed:
        row[k] = float(np.median([r[k] for r in rounds]))
    row["rounds"] = [{"round": r.get("round", i), **{k: r[k] for k in timed}} for i, r in enumerate(rounds)]
    # the rest is the first round's: the poses, faces and iterations should not change between rounds
    for k in ("poses", "faces_loaded", "iterations_per_query"):
        row[f"same_{k}_every_round"] = all(r.get(k) == rounds[0].get(k) for r in rounds)
    return row


def bench(a: argparse.Namespace) -> int:
    from . import io
    from .bench import decimated
    from .render.tiles import cut_tiles

    results = Path(a.results or Path("results") / a.dataset)
    data = Path(a.data or Path("data") / a.dataset)
    mesh = results / "mesh" / "mesh.ply"
    if not mesh.exists():
        log.error(f"{mesh} not found: run the workflow for dataset {a.dataset!r} first (make demo)")
        return 1
    if a.rounds < 1 or (a.far_m is not None and a.far_m <= 0):
        log.error(f"--rounds must be at least 1 and --far-m above 0, got {a.rounds} and {a.far_m}")
        return 1
    known = [v for v, _ in variants(a)]
    if a.only and set(a.only) - set(known):
        log.error(f"--only: no case {sorted(set(a.only) - set(known))}; with these arguments the cases are {known}")
        return 1
    work = Path(a.work)  # the arguments checked before the mesh is decimated (minutes)
    base = decimated(str(mesh), a.faces, work / f"{a.dataset}_{a.faces}.ply") if a.faces else str(mesh)
    cases = []
    for s in a.scales:
        k = int(round(s**0.5))
        if k * k != s:
            log.error(f"scale {s} is not a square (copies on a k x k grid)")
            return 1
        gap = f"_gap{a.gap_m:g}m" if a.gap_m and s > 1 else ""
        rep = replicate(base, k, work / f"{Path(base).stem}_x{s}{gap}.ply", a.gap_m)
        lod = f"_lod{a.lod_levels}x{a.lod_voxel_m:g}m" if a.lod_levels else ""
        tiles_dir = work / f"{Path(rep).stem}_tiles_{a.tile_size_m:g}m{lod}"
        if not (tiles_dir / "index.json").exists():
            t = time.perf_counter()
            index = cut_tiles(rep, tiles_dir, a.tile_size_m, a.lod_voxel_m, a.lod_levels)
            log.info(f"x{s}: {index['faces']:,d} faces cut into {len(index['tiles'])} tiles in {time.perf_counter() - t:.1f} s")
        index = json.loads((tiles_dir / "index.json").read_text())
        for label, tiles in variants(a):
            if a.only and label not in a.only:
                continue
            cases.append(
                {
                    "scale": s,
                    "label": label,
                    "mesh": rep,
                    "tiles_dir": str(tiles_dir),
                    "tiles": tiles,
                    "mesh_faces": index["faces"],
                    "data": str(data),
                    "results": str(results),
                    "queries": a.queries,
                    "iterations": a.iterations,
                    "threads": a.threads,
                    "features": a.features,
                    "renderer": a.renderer,
                }
            )
    # with several rounds, each round runs every case once, a case's scales one after the other, so that
    # the machine's own drift in speed (this VM's: up to 30 % between runs) falls on every scale alike
    order = sorted(cases, key=lambda c: (known.index(c["label"]), c["scale"]))
    runs: dict[tuple, list[dict]] = {}
    for rnd in range(a.rounds):
        for case in order:
            row = _run(case)
            if row is None:
                continue
            row["round"] = rnd
            runs.setdefault((case["scale"], case["label"]), []).append(row)
            log.info(
                f"round {rnd + 1}: x{case['scale']:<3d} {case['label']:18s} {row['faces_loaded']:>11,d} of {row['mesh_faces']:>11,d} faces: "
                f"setup {row['seconds_setup']:.1f} s, {row['seconds_per_query']:.1f} s/query ({row['iterations_per_query']:.1f} "
                f"iterations, {row['seconds_per_iteration']:.2f} s each), job of one query {row['seconds_job_one_query']:.1f} s, "
                f"rendering {row['seconds_render_per_query']:.2f} s/query, CPU {row['cpu_seconds_per_query']:.1f} / "
                f"{row['cpu_seconds_render_per_query']:.2f} s, peak {row['peak_rss_gb']:.2f} GB"
            )
    rows = [_pooled(runs[(c["scale"], c["label"])]) for c in cases if (c["scale"], c["label"]) in runs]
    # each case's poses against the truth, where the dataset has it: the copies are translations with the
    # original in place, so the queries' true poses hold at every scale
    truth_file = data / "ground_truth" / "poses.txt"
    if truth_file.exists():
        truth = io.read_poses(truth_file)
        for r in rows:
            r["truth_errors"] = t = truth_errors(r, truth)
            if t["accepted"]:
                log.info(
                    f"x{r['scale']:<3d} {r['label']:18s} against the truth: {t['accepted']} of {t['of']} accepted, median "
                    f"{100 * t['median'][0]:.1f} cm / {t['median'][1]:.3f} deg, largest {100 * t['max'][0]:.1f} cm / {t['max'][1]:.3f} deg"
                )
    # each case against the 1x whole mesh and against the same case at 1x: the ratio in each round (whose
    # cases ran back to back) and the median of those ratios; how far its poses are from theirs
    by = {(r["scale"], r["label"]): r for r in rows}
    for r in rows:
        for name, ref in (("1x", by.get((min(a.scales), "whole mesh"))), ("same_case_1x", by.get((min(a.scales), r["label"])))):
            if ref is None:
                continue
            for key in RATIO_KEYS:
                ratios = _ratios(r["rounds"], ref["rounds"], key)
                r[f"{key}_vs_{name}"] = float(np.median(ratios)) if ratios else None
                r[f"{key}_vs_{name}_rounds"] = ratios
            r[f"max_pose_difference_to_{name}"] = _max_pose_difference(r, ref)
        # an approximate case (far limit, levels of detail) against the exact case it approximates, same scale
        exact = by.get((r["scale"], exact_of(r["label"])))
        if exact is not None and exact is not r:
            r["max_pose_difference_to_exact"] = _max_pose_difference(r, exact)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps(
            {
                "dataset": a.dataset,
                "base_mesh": base,
                "gap_m": a.gap_m,
                "rounds": a.rounds,
                "cpu_count": os.cpu_count(),
                "cases": rows,
            },
            indent=1,
        )
    )
    log.info(f"written {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
