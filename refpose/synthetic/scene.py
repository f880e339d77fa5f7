"""Write a synthetic day/night dataset in the input layout of DESIGN.md.

    python -m refpose.synthetic.scene --preset tiny --seed 7 --out data/synthtown_tiny

Everything is deterministic from ``seed``: the same seed gives byte-identical files. The dataset is
assembled in a temporary folder beside ``out`` and moved into place only when complete.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import subprocess
import sys
import time
import zlib
from pathlib import Path

import cv2
import numpy as np

from .. import io
from . import sensor
from .render import TruthRenderer
from .shots import plan_shots
from .town import PRESETS, build_town, specs

_log = logging.getLogger("refpose.synthesize")

GENERATOR_VERSION = "2"


def _rng(seed: int, *keys) -> np.random.Generator:
    return np.random.default_rng([int(seed)] + [zlib.crc32(str(k).encode()) for k in keys])


def log(msg: str) -> None:
    _log.info(msg)


def _scene(town_spec, shot_spec, seed: int):
    """(town, renderer, shots) of a preset's specs (:func:`specs`) and seed: the same in every process that
    builds them."""
    t0 = time.perf_counter()
    town = build_town(town_spec, _rng(seed, "town"))
    log(
        f"town: {len(town.buildings)} buildings, {len(town.parts)} parts, {len(town.lamps)} lamps, "
        f"{len(town.materials)} materials ({time.perf_counter() - t0:.1f} s)"
    )
    renderer = TruthRenderer(
        town, sun_elevation_deg=_rng(seed, "sun").uniform(35, 50), sun_azimuth_deg=_rng(seed, "sun-az").uniform(0, 360)
    )
    return town, renderer, plan_shots(town, shot_spec, _rng(seed, "shots"), renderer.ray_scene)


def _render_shots(renderer, shots, seed: int, tmp: Path, save_depth: bool, which, total: int) -> dict:
    """Render and write the images of ``shots`` numbered ``which`` (1-based); {"day": [s], "night": [s]}."""
    timings = {"day": [], "night": []}
    for j, i in enumerate(which, start=1):
        s = shots[i - 1]
        t1 = time.perf_counter()
        rng = _rng(seed, "image", s.name)  # each image its own generator: the same in any process and order
        mode = "night" if s.kind == "night" else "day"
        radiance, depth, _ = renderer.render(s.camera, s.pose, mode, rng)
        img = sensor.night_image(radiance, rng) if mode == "night" else sensor.day_image(radiance, rng)
        io.write_image(tmp / "images" / s.name, img, quality=93)
        if save_depth:
            p = tmp / "ground_truth" / "depth" / (s.name.rsplit(".", 1)[0] + ".npz")
            p.parent.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(p, depth=depth.astype(np.float32))
        dt = time.perf_counter() - t1
        timings[mode].append(dt)
        if j == 1 or j % 10 == 0 or j == len(which):
            log(
                f"{i}/{total} {s.name} ({mode}, {s.camera.width}x{s.camera.height}, {dt:.2f} s; {j} of this process's {len(which)})"
            )
    return timings


def _render_worker() -> None:
    """A further process's share of the images: its job (JSON) on stdin, its timings written to the job's
    ``timings`` file. A fresh interpreter (not multiprocessing, whose children re-import the parent's main
    script: a Snakemake script is not importable), with its own OpenGL context and scene."""
    from ..log import logging_to

    job = json.load(sys.stdin)
    with logging_to(sys.stderr):  # the job's log: the process inherits its stderr
        _town, renderer, shots = _scene(*specs(job["preset"], job["overrides"]), job["seed"])
        if [s.name for s in shots] != job["names"]:  # cannot happen: the plan is deterministic
            raise RuntimeError("a render worker planned other images than the main process")
        try:
            t = _render_shots(renderer, shots, job["seed"], Path(job["tmp"]), job["save_depth"], job["which"], len(shots))
        finally:
            renderer.close()
    Path(job["timings"]).write_text(json.dumps(t))


def _start_worker(job: dict) -> subprocess.Popen:
    root = str(Path(__file__).resolve().parents[2])  # refpose importable where it is not installed (conda envs)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)}
    cmd = [sys.executable, "-c", "from refpose.synthetic.scene import _render_worker; _render_worker()"]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, env=env, text=True)
    proc.stdin.write(json.dumps(job))
    proc.stdin.close()
    return proc


def synthesize(
    out: str | Path,
    preset: str = "default",
    seed: int = 0,
    save_depth: bool = False,
    overrides: dict | None = None,
    threads: int = 1,
) -> dict:
    """Generate the dataset into ``out``; returns the summary written to ``out/scene.json``. The images are
    rendered by ``threads`` processes, each every ``threads``-th image: the files are the same on any
    number (each image has its own random generator)."""
    t_start = time.perf_counter()
    out = Path(out)
    tmp = out.parent / f".{out.name}.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "images").mkdir(parents=True)
    (tmp / "ground_truth").mkdir()

    town_spec, shot_spec = specs(preset, overrides)
    town, renderer, shots = _scene(town_spec, shot_spec, seed)
    log(
        f"planned {len(shots)} images: "
        + ", ".join(f"{k} {sum(s.kind == k for s in shots)}" for k in ("db", "sequence", "extra", "night"))
    )

    n, k = len(shots), max(1, min(int(threads), len(shots)))
    shares = [range(1 + j, n + 1, k) for j in range(k)]  # interleaved: day and night images in every share
    job = {"preset": preset, "seed": int(seed), "overrides": overrides, "names": [s.name for s in shots], "tmp": str(tmp)}
    workers = [
        (_start_worker({**job, "save_depth": save_depth, "which": list(w), "timings": str(t)}), t)
        for j, w in enumerate(shares[1:], start=1)
        for t in [tmp / f".render-worker-{j}.json"]
    ]
    try:
        timings = _render_shots(renderer, shots, seed, tmp, save_depth, shares[0], n)
    finally:
        renderer.close()
        for proc, _ in workers:
            proc.wait()
    for proc, t in workers:  # a worker's failure fails the dataset: nothing is moved into place
        if proc.returncode != 0:
            raise RuntimeError(f"a process rendering images exited with status {proc.returncode} (its messages are above)")
        for mode, ts in json.loads(t.read_text()).items():
            timings[mode] += ts
        t.unlink()

    by = lambda k: [s for s in shots if s.kind == k]  # noqa: E731
    db, seq, extra, night = by("db"), by("sequence"), by("extra"), by("night")
    hdr = f"synthtown preset={preset} seed={seed} (refpose synthetic generator v{GENERATOR_VERSION})"
    io.write_image_list(tmp / "db_images.txt", [s.name for s in db], header=hdr + "\ndatabase images")
    io.write_cameras(
        tmp / "db_intrinsics.txt",
        {s.name: s.camera for s in db + seq + extra},
        header=hdr + "\nname MODEL width height params... (database, sequence and extra day images)",
    )
    io.write_image_list(
        tmp / "extra_day_images.txt", [s.name for s in extra], header=hdr + "\nday photos taken beside night queries"
    )
    io.write_image_list(tmp / "sequences.txt", [s.name for s in seq], header=hdr + "\nsequence frames, in capture order")
    io.write_cameras(
        tmp / "queries_with_intrinsics.txt",
        {s.name: s.camera for s in night},
        header=hdr + "\nnight queries: name MODEL width height params...",
    )
    io.write_pairs(
        tmp / "day_night_pairs.txt", [(s.name, s.pair) for s in night if s.pair], header=hdr + "\nnight_query day_image"
    )
    io.write_poses(
        tmp / "initial_poses.txt",
        {s.name: s.initial for s in night if s.initial is not None},
        header=hdr + "\ninitial poses (as from a human annotator: 0.3-3 m, 1-5 deg off)\nname qw qx qy qz tx ty tz",
    )
    io.write_scale_reference(
        tmp / "scale_reference.txt",
        {s.name: s.pose.center for s in db},
        header=hdr + "\nknown camera centres of database images (metres): name x y z",
    )
    io.write_poses(
        tmp / "ground_truth" / "poses.txt",
        {s.name: s.pose for s in shots},
        header=hdr + "\ntrue cam_from_world of every image: name qw qx qy qz tx ty tz",
    )
    _write_mesh(town, tmp / "ground_truth" / "mesh.ply")
    io.write_json(tmp / "ground_truth" / "surface_classes.json", surface_classes(town))
    meta = {s.name: {"kind": s.kind, "region": s.region, "pair": s.pair} for s in shots}
    io.write_json(tmp / "ground_truth" / "images.json", meta)
    _preview(tmp, shots)
    summary = {
        "generator": f"refpose.synthetic v{GENERATOR_VERSION}",
        "preset": preset,
        "seed": int(seed),
        "counts": {k: len(v) for k, v in (("db", db), ("sequence", seq), ("extra", extra), ("night", night))},
        "night_paired": sum(1 for s in night if s.pair),
        "night_with_initial_pose": sum(1 for s in night if s.initial is not None),
        "sparse_street": town_spec.sparse_street,
        "n_buildings": len(town.buildings),
        "n_lamps": len(town.lamps),
        "n_faces": int(sum(len(p.F) for p in town.parts)),
        "weak_walls": sum(1 for w in town.walls if w[1] == "weak"),
    }
    log("seconds per image: " + ", ".join(f"{k} {np.mean(v):.2f}" for k, v in timings.items() if v))
    io.write_json(tmp / "scene.json", summary)
    _move_into_place(tmp, out)
    log(f"wrote {out} in {time.perf_counter() - t_start:.1f} s")
    return summary


def _write_mesh(town, path: Path) -> None:
    """The true surface (metres) as a binary PLY with a flat colour per part."""
    import open3d as o3d

    V, F, part = town.mesh_arrays()
    colors = []
    for p in town.parts:
        m = town.materials[p.material]
        c = np.asarray(m.albedo.reshape(-1, 3).mean(0) if m.albedo is not None else m.color, np.float64) / 255
        colors.append(np.repeat(c[None], len(p.V), 0))
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(F.astype(np.int32)))
    mesh.vertex_colors = o3d.utility.Vector3dVector(np.concatenate(colors))
    with io.atomic_path(path) as tmp:
        if not o3d.io.write_triangle_mesh(str(tmp), mesh, write_ascii=False, compressed=False):
            raise RuntimeError(f"could not write {path}")


SURFACE_CLASSES = ("ground", "facade", "facade_weak", "other")


def surface_classes(town) -> dict:
    """The class of every face of the true mesh (the order of ``town.mesh_arrays()``): the ground,
    textured facades, the blank weakly textured facades, and everything else (back walls, roofs,
    furniture, lamps). The mesh evaluation reports completeness per class."""
    facades = [k for k in town.materials if k.startswith("facade/")]
    # both were made in the same loop, in the same order
    weak = {key: wall[1] == "weak" for key, wall in zip(facades, town.walls)}
    classes = []
    for p in town.parts:
        m = p.material
        if m.split("/")[0] == "ground":
            c = "ground"
        elif m in weak:
            c = "facade_weak" if weak[m] else "facade"
        else:
            c = "other"
        classes += [SURFACE_CLASSES.index(c)] * len(p.F)
    return {"classes": list(SURFACE_CLASSES), "face_class": classes}


def _preview(root: Path, shots) -> None:
    """A contact sheet: extra day photos beside their night queries, and a few database images."""
    pairs = [(s.pair, s.name) for s in shots if s.kind == "night" and s.pair][:4]
    db = [s.name for s in shots if s.kind == "db"]
    db = db[:: max(1, len(db) // 4)][:4]
    tw = 360

    def thumb(name, label):
        img = io.read_image(root / "images" / name)
        th = int(round(img.shape[0] * tw / img.shape[1]))
        t = cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA)
        t = cv2.resize(t, (tw, int(tw * 0.75)))
        (lw, lh), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
        cv2.rectangle(t, (0, 0), (lw + 10, lh + 10), (0, 0, 0), -1)
        cv2.putText(t, label, (5, lh + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        return t

    rows = []
    for d, n in pairs:
        rows.append(np.concatenate([thumb(d, f"day {d}"), thumb(n, f"night {n}")], 1))
    if db:
        r = [thumb(n, n) for n in db] + [np.zeros((int(tw * 0.75), tw, 3), np.uint8)] * (4 - len(db))
        rows.append(np.concatenate(r[:2], 1))
        rows.append(np.concatenate(r[2:4], 1))
    io.write_image(root / "preview.jpg", np.concatenate(rows, 0), quality=90)


def _move_into_place(tmp: Path, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for item in sorted(tmp.iterdir()):
        dst = out / item.name
        if dst.is_dir() and not dst.is_symlink():
            shutil.rmtree(dst)
        elif dst.exists():
            dst.unlink()
        item.replace(dst)
    tmp.rmdir()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="dataset folder to write (data/<ds>)")
    ap.add_argument("--preset", default="default", choices=sorted(PRESETS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--save-depth", action="store_true", help="also write ground_truth/depth/<image>.npz")
    ap.add_argument("--threads", type=int, default=1, help="processes rendering the images (the same files on any number)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=JSON", help="override a preset field, e.g. n_db=40")
    a = ap.parse_args(argv)
    overrides = {}
    for kv in a.set:
        k, _, v = kv.partition("=")
        overrides[k] = json.loads(v)
    from ..log import logging_to

    try:
        with logging_to(sys.stdout):
            synthesize(a.out, a.preset, a.seed, a.save_depth, overrides, threads=a.threads)
    except (ValueError, RuntimeError) as e:
        print(f"[synthesize] error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
