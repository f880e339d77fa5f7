"""Screened Poisson surface from the fused points (Open3D), trimmed so that no surface is invented far
from the data, coloured from the points, and decimated to a face budget."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError, RefposeError
from .conf import MeshConf


def poisson_mesh(pcd, conf: MeshConf = MeshConf(), threads: int = 1):
    """(mesh, stats) from an oriented, coloured point cloud; Poisson and the nearest-point queries run
    on ``threads`` threads."""
    import open3d as o3d  # here, not above: the workflow imports MeshConf to know the meshing step's keys
    from scipy.spatial import cKDTree

    stats = {}
    every = None  # the tree of every fused point, where isolated ones are dropped
    if conf.outlier_neighbours > 0:
        every = cKDTree(np.asarray(pcd.points))
        pcd, stats["isolated_points"] = drop_isolated(pcd, conf.outlier_neighbours, conf.outlier_radius_m, threads, every)
    mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        pcd, depth=conf.poisson_depth, linear_fit=False, n_threads=threads
    )
    dens = np.asarray(dens)
    stats.update(poisson_vertices=len(mesh.vertices), poisson_faces=len(mesh.triangles))
    pts = np.asarray(pcd.points)
    tree = cKDTree(pts)  # the points Poisson saw: they colour the mesh
    trim_tree = every if every is not None and conf.trim_to_all_points else tree
    V = np.asarray(mesh.vertices)
    dist, _ = trim_tree.query(V, k=1, workers=threads)
    drop = (dens < np.quantile(dens, conf.density_quantile)) | (dist > conf.trim_distance)
    mesh.remove_vertices_by_mask(drop)
    mesh.remove_unreferenced_vertices()
    stats["trimmed_vertices"] = int(drop.sum())
    if len(mesh.triangles) > conf.max_faces:
        mesh = mesh.simplify_quadric_decimation(conf.max_faces)
        stats["decimated_to"] = conf.max_faces
    V = np.asarray(mesh.vertices)
    _, nn = tree.query(V, k=1, workers=threads)
    mesh.vertex_colors = o3d.utility.Vector3dVector(np.asarray(pcd.colors)[nn])
    mesh.compute_vertex_normals()
    stats["vertices"], stats["faces"] = len(mesh.vertices), len(mesh.triangles)
    return mesh, stats


def drop_isolated(pcd, k: int, radius: float, threads: int = 1, tree=None):
    """(the cloud without its isolated points, how many were dropped): a point is isolated where its
    ``k``-th nearest other point is farther than ``radius``. On the fused cloud's voxel grid a surface
    gives every point dozens of neighbours within 10 cm; a wrong depth that one view confirmed by chance
    floats alone, and Poisson would wrap a surface around it (on synthtown, 8 within 0.12 m: 72 % of the
    points so dropped are more than 10 cm off the true surface, against 7 % of those kept). ``tree``: a
    scipy cKDTree of the cloud's points, where the caller has one."""
    from scipy.spatial import cKDTree

    P = np.asarray(pcd.points)
    if len(P) <= k:
        raise RefposeError(f"the fused cloud has {len(P)} points: too few for mvs.outlier_neighbours={k}")
    tree = cKDTree(P) if tree is None else tree
    dist, _ = tree.query(P, k=[k + 1], workers=threads)  # the point itself is its nearest
    keep = np.flatnonzero(dist[:, 0] <= radius)
    if len(keep) == 0:
        raise RefposeError(f"every fused point is isolated (mvs.outlier_neighbours={k}, mvs.outlier_radius_m={radius})")
    return pcd.select_by_index(keep), int(len(P) - len(keep))


def check_mesh(path, shown_as=None) -> dict:
    """Check that the PLY mesh ``path`` can serve the renderers: it loads whole
    (:func:`refpose.io.read_mesh`), has faces and has vertex colours. Return {"vertices", "faces"};
    raise RefposeError naming the file (``shown_as``: the name to give it, e.g. the target of a
    temporary file) and what is wrong."""
    from .. import io

    name = Path(shown_as or path)
    try:
        mesh = io.read_mesh(path)
    except InputError as e:
        raise RefposeError(f"{name}: the mesh cannot serve the refinement: {e.problem}") from None
    return check_mesh_content(mesh, name)


def check_mesh_content(mesh, name) -> dict:
    """:func:`check_mesh` of an Open3D mesh in memory (``name``: the file it is or will be)."""
    if len(mesh.triangles) == 0:
        raise RefposeError(
            f"{name}: the mesh has no faces ({len(mesh.vertices)} vertices): nothing survived the trimming? "
            "(mvs.density_quantile, mvs.trim_distance; see fusion_report.json for the fused points)"
        )
    if not mesh.has_vertex_colors():
        raise RefposeError(f"{name}: the mesh has no vertex colours (the renderings would be flat grey)")
    return {"vertices": len(mesh.vertices), "faces": len(mesh.triangles)}
