"""Accuracy and completeness of the reconstructed mesh against the true surface
(``results/<ds>/gt/mesh.json``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import open3d as o3d

from .. import io
from ..visibility import views_seeing
from .common import MESH_TOLERANCE_M


def _scene(mesh) -> "o3d.t.geometry.RaycastingScene":
    sc = o3d.t.geometry.RaycastingScene()
    sc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return sc


def seen_by(
    points: np.ndarray,
    normals: np.ndarray,
    cameras: list,
    scene,
    min_views: int = 2,
    max_dist: float = 1e9,
    max_incidence_deg: float = 84.0,
) -> np.ndarray:
    """Mask of the points seen by at least ``min_views`` of ``cameras`` ((pycolmap.Camera, Pose)): in the
    image, in front, unoccluded (ray cast against the true surface), nearer than ``max_dist`` and less
    than ``max_incidence_deg`` off the surface normal (:func:`refpose.visibility.views_seeing`, the test
    the synthetic generator's coverage guarantee uses)."""
    return views_seeing(points, normals, cameras, scene, max_dist=max_dist, max_incidence_deg=max_incidence_deg) >= min_views


def evaluate(
    truth_path: Path,
    mesh_path: Path,
    db_cameras: dict,
    truth_poses: dict,
    db_names: list[str],
    surface_classes: Path | None = None,
    n_samples: int = 300_000,
    seed: int = 0,
    samples: dict | None = None,
) -> dict:
    """Accuracy (reconstructed samples to the true surface) and completeness (true samples that at
    least two database images see, to the reconstruction) of the mesh ``mesh_path`` against the true
    mesh ``truth_path``; the database images' cameras ({name: pycolmap.Camera}) and true poses decide
    what is seen. ``surface_classes``: ground_truth/surface_classes.json, for completeness per class and
    for where the inaccurate surface lies (``accuracy_by_class``: the mesh's samples by the class of the
    nearest true face). ``samples``: a dict that receives the samples behind the figures, for
    :func:`refpose.figures.mesh_error_map`: ``mesh`` (N, 3) with ``accuracy`` (N,) in metres, ``true``
    (M, 3), the seen true samples, with ``distance`` (M,) to the mesh."""
    truth = o3d.io.read_triangle_mesh(str(truth_path))
    rec = io.read_mesh(mesh_path)  # InputError naming the file when it is cut short, no PLY, has NaN vertices, ...
    if len(rec.triangles) == 0:
        return {
            "n_faces": 0,
            "accuracy_median_m": None,
            "accuracy_p90_m": None,
            "completeness_5cm": 0.0,
            "completeness_10cm": 0.0,
        }
    o3d.utility.random.seed(seed)
    truth.compute_triangle_normals()
    s_rec = np.asarray(rec.sample_points_uniformly(n_samples).points)
    gt_scene = _scene(truth)
    acc = gt_scene.compute_distance(o3d.core.Tensor(s_rec.astype(np.float32))).numpy()
    sample = truth.sample_points_uniformly(n_samples, use_triangle_normal=True)
    P, N = np.asarray(sample.points), np.asarray(sample.normals)
    cameras = [(db_cameras[n], truth_poses[n]) for n in db_names if n in db_cameras and n in truth_poses]
    seen = seen_by(P, N, cameras, gt_scene)
    dist = _scene(rec).compute_distance(o3d.core.Tensor(P.astype(np.float32))).numpy()
    comp = dist[seen]
    # the same where two database images resolve the surface: within 30 m, less than 70° incidence
    near = seen_by(P, N, cameras, gt_scene, max_dist=30.0, max_incidence_deg=70.0)
    ground = np.abs(N[:, 2]) > 0.9
    by_class = _by_class(surface_classes, gt_scene, P, seen, dist, s_rec, acc) if surface_classes else {}
    if samples is not None:
        samples.update(mesh=s_rec, accuracy=acc, true=P[seen], distance=comp)
    return {
        "n_faces": len(rec.triangles),
        "n_vertices": len(rec.vertices),
        "accuracy_median_m": float(np.median(acc)),
        "accuracy_p90_m": float(np.percentile(acc, 90)),
        "accuracy_beyond_10cm": float(np.mean(acc > MESH_TOLERANCE_M)),
        "completeness_5cm": float(np.mean(comp < 0.05)) if len(comp) else None,
        "completeness_10cm": float(np.mean(comp < MESH_TOLERANCE_M)) if len(comp) else None,
        "completeness_10cm_ground": float(np.mean(dist[seen & ground] < MESH_TOLERANCE_M)) if (seen & ground).any() else None,
        "completeness_10cm_walls_and_objects": float(np.mean(dist[seen & ~ground] < MESH_TOLERANCE_M))
        if (seen & ~ground).any()
        else None,
        "completeness_10cm_within_30m_70deg": float(np.mean(dist[near] < MESH_TOLERANCE_M)) if near.any() else None,
        "true_samples_seen_by_2_db_images": int(seen.sum()),
        "true_samples": int(len(P)),
        **by_class,
    }


def _by_class(path: Path, scene, P: np.ndarray, seen: np.ndarray, dist: np.ndarray, S: np.ndarray, acc: np.ndarray) -> dict:
    """Completeness (10 cm) and share of the seen true surface per surface class, where the dataset
    labels the faces of its true mesh (``ground_truth/surface_classes.json``, written by the synthetic
    generator: ground, textured facades, weakly textured facades, other); and where the accuracy tail
    lies: the reconstructed samples ``S`` (accuracy ``acc``) by the class of their nearest true face, each
    class's share of the mesh, its accuracy p90 and its share of the samples more than 10 cm off."""
    lab = json.loads(Path(path).read_text())
    face_class = np.asarray(lab["face_class"])

    def classes(X):
        fid = scene.compute_closest_points(o3d.core.Tensor(X.astype(np.float32)))["primitive_ids"].numpy()
        return face_class[fid] if fid.max() < len(face_class) else None  # None: labels of another mesh

    cls, rec_cls = classes(P), classes(S)
    if cls is None or rec_cls is None:
        return {}
    comp, share, accuracy = {}, {}, {}
    far = acc > MESH_TOLERANCE_M
    for i, name in enumerate(lab["classes"]):
        m = seen & (cls == i)
        if m.any():
            comp[name] = float(np.mean(dist[m] < MESH_TOLERANCE_M))
            share[name] = float(m.sum() / seen.sum())
        r = rec_cls == i
        if r.any():
            accuracy[name] = {
                "mesh_share": float(r.mean()),
                "p90_m": float(np.percentile(acc[r], 90)),
                "beyond_10cm": float(far[r].mean()),
                "share_of_beyond_10cm": float((far & r).sum() / far.sum()) if far.any() else 0.0,
            }
    return {"completeness_10cm_by_class": comp, "seen_share_by_class": share, "accuracy_by_class": accuracy}
