"""Exports of a packaged dataset to the formats localization tools read, written from the packaged tables
(never from the workflow's intermediates), on the same public / withheld split:

* **visuallocalization.net** (withheld): the reference poses as a submission file,
  ``name qw qx qy qz tx ty tz`` (cam_from_world), with full names and, where the file names alone are
  unique, with file names only (as Aachen Day-Night's submissions name the night queries);
* **kapture 1.1**: ``public/exports/kapture/`` the reference model (``sensors/sensors.txt``,
  ``records_camera.txt``, ``trajectories.txt``; with ``points``: ``reconstruction/points3d.txt``,
  ``observations.txt`` and the keypoints ``reconstruction/keypoints/colmap/<image>.kpt``);
  ``withheld/exports/kapture/`` the queries with their reference poses (sensors, records, trajectories).
  kapture's trajectories are world-to-device transforms: COLMAP's cam_from_world, unchanged. The images
  are not copied (kapture expects them under ``sensors/records_data/``: link the dataset's images/ there);
* **COLMAP** (withheld): ``withheld/exports/colmap_queries/``, the released queries as a model of their own
  (their cameras and reference poses, no points), binary, to open beside ``public/model`` in COLMAP's GUI
  (File > Import model, one after the other).

The format's header lines are kapture's own (``# kapture format: 1.1`` then the column line), so that
kapture's readers take the files (tests/test_package.py reads them back)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import io
from ..poses import Pose
from . import schema

KAPTURE_VERSION = "# kapture format: 1.1"
KEYPOINTS_TYPE = "colmap"  # the keypoints' type name in kapture (the reference model's features)

VISLOC_FULL = "withheld/exports/visuallocalization_reference_poses.txt"
VISLOC_BASENAME = "withheld/exports/visuallocalization_reference_poses_basenames.txt"
KAPTURE_MAPPING = "public/exports/kapture"
KAPTURE_QUERY = "withheld/exports/kapture"
COLMAP_QUERIES = "withheld/exports/colmap_queries"


def _poses(dataset) -> dict[str, Pose]:
    return {
        r["name"]: Pose([r["qw"], r["qx"], r["qy"], r["qz"]], [r["tx"], r["ty"], r["tz"]])
        for r in schema.read_table(dataset, "reference_poses").to_pylist()
    }


def _cameras(dataset) -> dict[str, dict]:
    return {
        r["name"]: {"model": r["camera_model"], "width": r["width"], "height": r["height"], "params": list(r["params"])}
        for r in schema.read_table(dataset, "queries").to_pylist()
    }


def visuallocalization(dataset, out_full, out_basename) -> bool:
    """The submission files of the reference poses; the basename variant only where file names are unique
    (else an empty file saying so). Returns whether the basename variant holds the poses."""
    poses = _poses(dataset)
    head = "reference poses (refpose package): name qw qx qy qz tx ty tz, COLMAP cam_from_world (world to camera)"
    io.write_poses(out_full, poses, header=head)
    base = {}
    for n, p in poses.items():
        base.setdefault(Path(n).name, []).append((n, p))
    unique = all(len(v) == 1 for v in base.values())
    if unique:
        io.write_poses(out_basename, {b: v[0][1] for b, v in base.items()}, header=head + "\nnames: file names only")
    else:
        dup = sorted(b for b, v in base.items() if len(v) > 1)
        io.write_text(out_basename, f"# not written: file names are not unique ({', '.join(dup[:5])}); use the full names\n")
    return unique


# --- kapture ---------------------------------------------------------------------------------------


def _kapture_table(path: Path, columns: str, rows) -> None:
    lines = [KAPTURE_VERSION, "# " + columns] + [", ".join(str(v) for v in r) for r in rows]
    io.write_text(path, "\n".join(lines) + "\n")


def _num(v) -> str:
    return repr(float(v))


def write_kapture(out: Path, cameras: dict[str, dict], images: dict[str, tuple[str, Pose]], sensor_names=None) -> None:
    """sensors.txt (one camera sensor per key of ``cameras``: {sensor_id: camera record}),
    records_camera.txt and trajectories.txt (``images``: {image name: (sensor_id, pose)}, timestamps
    0, 1, ... in the given order)."""
    out = Path(out)
    _kapture_table(
        out / "sensors" / "sensors.txt",
        "sensor_id, name, sensor_type, [sensor_params]+",
        [
            [
                sid,
                (sensor_names or {}).get(sid, sid),
                "camera",
                c["model"],
                int(c["width"]),
                int(c["height"]),
                *map(_num, c["params"]),
            ]
            for sid, c in cameras.items()
        ],
    )
    items = list(images.items())
    _kapture_table(
        out / "sensors" / "records_camera.txt",
        "timestamp, device_id, image_path",
        [[i, sid, n] for i, (n, (sid, _)) in enumerate(items)],
    )
    _kapture_table(
        out / "sensors" / "trajectories.txt",
        "timestamp, device_id, qw, qx, qy, qz, tx, ty, tz",
        [[i, sid, *map(_num, p.q), *map(_num, p.t)] for i, (_, (sid, p)) in enumerate(items)],
    )


def kapture_mapping(model_dir, out, points: bool = True) -> dict:
    """The reference model (COLMAP) as a kapture: sensors, records, trajectories; with ``points`` also its
    3D points (with colours), their observations and the images' keypoints. Returns counts."""
    import pycolmap

    from ..cameras import camera_to_line
    from ..poses import image_pose

    rec = pycolmap.Reconstruction(str(model_dir))
    cams = {}
    for cid, cam in sorted(rec.cameras.items()):
        f = camera_to_line(cam).split()
        cams[f"cam{cid}"] = {"model": f[0], "width": int(f[1]), "height": int(f[2]), "params": [float(v) for v in f[3:]]}
    ims = sorted((im for im in rec.images.values() if im.has_pose), key=lambda im: im.name)
    write_kapture(out, cams, {im.name: (f"cam{im.camera_id}", image_pose(im)) for im in ims})
    counts = {"images": len(ims), "cameras": len(cams), "points": 0}
    if not points:
        return counts
    out = Path(out)
    kdir = out / "reconstruction" / "keypoints" / KEYPOINTS_TYPE
    _kapture_table(kdir / "keypoints.txt", "name, dtype, dsize", [[KEYPOINTS_TYPE, "float32", 2]])
    for im in ims:
        xy = np.array([p.xy for p in im.points2D], dtype=np.float32).reshape(-1, 2)
        with io.atomic_path(kdir / f"{im.name}.kpt") as tmp:
            xy.tofile(tmp)
    pids = sorted(rec.points3D)
    row = {pid: i for i, pid in enumerate(pids)}
    names = {im.image_id: im.name for im in ims}
    pts = [[*map(_num, rec.points3D[p].xyz), *map(lambda c: _num(int(c)), rec.points3D[p].color)] for p in pids]
    io.write_text(
        out / "reconstruction" / "points3d.txt",
        "\n".join([KAPTURE_VERSION, "# X, Y, Z, R, G, B"] + [", ".join(r) for r in pts]) + "\n",
    )
    obs = []
    for p in pids:
        els = sorted((names[e.image_id], e.point2D_idx) for e in rec.points3D[p].track.elements if e.image_id in names)
        if els:
            obs.append([row[p], KEYPOINTS_TYPE, *[v for e in els for v in e]])
    _kapture_table(out / "reconstruction" / "observations.txt", "point3d_id, keypoints_type, [image_path, feature_id]*", obs)
    counts["points"] = len(pids)
    return counts


def kapture_query(dataset, out) -> int:
    """The released queries as a kapture: one sensor per query (its own intrinsics), its record and its
    reference pose as trajectory. Returns the number of queries."""
    poses, cams = _poses(dataset), _cameras(dataset)
    sensors = {f"q{i:06d}": cams[n] for i, n in enumerate(poses)}
    names = {f"q{i:06d}": n for i, n in enumerate(poses)}
    write_kapture(out, sensors, {n: (f"q{i:06d}", p) for i, (n, p) in enumerate(poses.items())}, sensor_names=names)
    return len(poses)


# --- COLMAP ----------------------------------------------------------------------------------------


def colmap_queries(dataset, out) -> int:
    """The released queries as a COLMAP model of their own (binary): a camera per query, its reference
    pose, no points."""
    import pycolmap

    from ..io import cameras_from_records

    poses, cams = _poses(dataset), _cameras(dataset)
    pc = cameras_from_records({n: cams[n] for n in poses})
    rec = pycolmap.Reconstruction()
    for i, (n, p) in enumerate(poses.items(), 1):
        cam = pc[n]
        cam.camera_id = i
        rec.add_camera_with_trivial_rig(cam)
        rec.add_image_with_trivial_frame(
            pycolmap.Image(name=n, points2D=pycolmap.Point2DList(), camera_id=i, image_id=i), p.to_rigid3d()
        )
    with io.atomic_dir(out) as tmp:
        rec.write(str(tmp))
    return len(poses)


def export_all(dataset, points: bool = True) -> dict:
    """Every export of the packaged dataset ``dataset`` (its paths above); returns counts for the log."""
    import shutil

    d = Path(dataset)
    unique = visuallocalization(d, d / VISLOC_FULL, d / VISLOC_BASENAME)
    for sub in (KAPTURE_MAPPING, KAPTURE_QUERY, COLMAP_QUERIES):
        shutil.rmtree(d / sub, ignore_errors=True)
    m = kapture_mapping(d / schema.PUBLIC_MODEL, d / KAPTURE_MAPPING, points)
    n = kapture_query(d, d / KAPTURE_QUERY)
    colmap_queries(d, d / COLMAP_QUERIES)
    return {"queries": n, "basenames_unique": unique, "mapping": m}
