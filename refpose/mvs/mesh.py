"""Screened Poisson surface from the fused points (Open3D), trimmed so that no surface is invented far
from the data, coloured from the points, and decimated to a face budget."""

from __future__ import annotations

import numpy as np

from .conf import MeshConf


def poisson_mesh(pcd, conf: MeshConf = MeshConf(), threads: int = 1):
    """(mesh, stats) from an oriented, coloured point cloud; Poisson and the nearest-point queries run
    on ``threads`` threads."""
    import open3d as o3d  # here, not above: the workflow imports MeshConf to know the meshing step's keys
    from scipy.spatial import cKDTree

    mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        pcd, depth=conf.poisson_depth, linear_fit=False, n_threads=threads
    )
    dens = np.asarray(dens)
    stats = {"poisson_vertices": len(mesh.vertices), "poisson_faces": len(mesh.triangles)}
    pts = np.asarray(pcd.points)
    tree = cKDTree(pts)
    V = np.asarray(mesh.vertices)
    dist, nn = tree.query(V, k=1, workers=threads)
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
