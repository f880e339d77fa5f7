"""The ``mvs`` settings, the config section's keys and their defaults, by step (:data:`STEP_CONFS`):
which settings the depth maps, the fusion and the meshing read, so that changing a meshing setting does
not recompute depth maps. Light to import (no pycolmap, Open3D or torch): the workflow reads it while it
builds its DAG. tests/test_config.py checks that the schema agrees."""

from __future__ import annotations

from dataclasses import dataclass

from ..config import Section, unknown_key
from ..errors import ConfigError
from .stereo import NCC_EPS


@dataclass(frozen=True)
class BackendConf(Section):
    """Which dense reconstruction computes the depth maps; their fusion follows it."""

    backend: str = "auto"  # auto: COLMAP's PatchMatch where pycolmap has CUDA, else the CPU plane sweep | cpu | colmap


@dataclass(frozen=True)
class WorkspaceConf(Section):
    """The views the CPU stereo works on (:mod:`refpose.mvs.workspace`): their size, their source views
    and their depth ranges."""

    max_image_size: int = 512  # long side of the undistorted views
    num_sources: int = 6  # source views per view ...
    near_sources: int = 3  # ... of which this many are the nearest ones looking the same way (0: covisibility only)
    source_coverage: bool = True  # ... and the others are chosen for what they add to the coverage of the view's sparse points
    min_plane_distance: float = 1.0  # metres: the nearest plane of a dominant-direction family


# the ``mvs`` settings of each step: together the section's keys, each in one dataclass (BackendConf's in two steps)
@dataclass(frozen=True)
class StereoConf(Section):
    """A view's depth map from its sources (``mvs`` settings of the depth step, with
    :class:`refpose.mvs.pipeline.WorkspaceConf` and :class:`refpose.mvs.pipeline.BackendConf`)."""

    coarse_planes: int = 96
    family_planes: int = 64  # planes of each dominant-direction family
    coarse_scale: float = 0.5  # resolution of the coarse sweeps (fraction of the view's)
    plane_families: bool = True  # sweep the dominant directions too (else fronto-parallel only)
    fine_steps: int = 8  # hypotheses on each side of the coarse estimate
    fine_span: float = 2.0  # the fine window covers ± this many coarse plane steps
    census_radius: int = 3
    cost: str = "ncc"  # ncc | census | both (the mean of the two)
    ncc_window: int = 7
    ncc_eps: float = NCC_EPS  # windows whose std product is below this are flat (no cost)
    best_k: int = 2  # sources that count at each pixel and hypothesis (the best ones)
    # where only one source sees a pixel (best_k 2): its cost plus this (< 0: the mean with a miss, cost 1)
    single_source_penalty: float = 0.05
    p1: float = 0.1  # SGM penalties (costs are in 0..1 for census, 0..2 for 1 − NCC)
    p2: float = 1.0
    paths: int = 4
    max_cost: float = 0.3  # reject pixels whose best-k cost is higher
    # second pass, once every view has a depth map (:func:`propagate`)
    propagation: bool = True
    propagation_iterations: int = 2
    propagation_passes: int = 1  # passes over all views; each starts from the previous pass's maps
    propagation_offsets: tuple[int, ...] = (4, 16, 64)  # pixels: plane hypotheses from the depths this far away
    propagation_max_cost: float = 0.45  # a propagated depth is kept at or below this cost


@dataclass(frozen=True)
class FusionConf(Section):
    """Which depths the views confirm, and the fused cloud's resolution (``mvs`` settings of the fusion step)."""

    min_consistent: int = 1  # views (of the neighbours) that must agree with a pixel's depth
    max_reproj_px: float = 2.0  # forward-backward reprojection error (COLMAP's default)
    max_rel_depth: float = 0.01  # relative depth difference (COLMAP's default)
    voxel: float = 0.03  # metres: the fused cloud's resolution
    stride: int = 1  # use every stride-th pixel of each depth map
    neighbours: int = 12  # views that may confirm a view's depths (best covisibility first)
    free_space_margin: float = 0.02  # a view whose depth is this much (relative) behind a point sees through it
    max_violations_ratio: float = 1.0  # drop points seen through by more views than this × the confirming ones
    max_grazing_gain: float = 1.0  # tolerances × 1/cos(incidence on the source's surface), at most this (1: COLMAP's fixed ones)
    grazing_max_normal_deg: float = 15.0  # ... only where the confirming view's surface normal is within this of the point's


@dataclass(frozen=True)
class MeshConf(Section):
    """The surface from the fused cloud (``mvs`` settings of the meshing step)."""

    poisson_depth: int = 11
    outlier_neighbours: int = 0  # drop fused points whose outlier_neighbours-th nearest other point is ... (0: off)
    outlier_radius_m: float = 0.12  # ... farther than this (metres): isolated depths, mostly wrong
    trim_to_all_points: bool = True  # trim_distance counts from every fused point, the isolated ones included
    density_quantile: float = 0.02  # drop vertices whose Poisson density is in this lowest quantile
    trim_distance: float = 0.10  # metres: drop vertices farther than this from every fused point
    max_faces: int = 2_000_000  # decimate (quadric) above this


@dataclass(frozen=True)
class TextureConf(Section):
    """The ``mvs`` settings of the texture step (rule mesh_texture)."""

    texture: bool = True  # bake a texture and render it in the refinement (false: the vertex colours)
    texel_m: float = 0.015  # metres: a texel's side on the surface
    texture_max_square: int = 48  # a face's square of texels has at most this many on a side
    texture_max_atlas_px: int = 16384  # the atlas's largest side (OpenGL's texture limit on Mesa)
    texture_visibility_stride: int = 2  # one ray per stride × stride pixels picks each face's view
    texture_occlusion_tolerance: float = 0.03  # relative depth behind the view's surface at which a texel is occluded
    # a view's pixels count x 1/(1 + (sigma/this)^2), sigma its centre's first-order uncertainty (0: all alike)
    texture_pose_sigma_m: float = 0.005
    texture_blend_views: int = 1  # a face's texels: the score-weighted mean of its this many best views


@dataclass(frozen=True)
class PlaneConf(Section):
    """The planar fill of the fused cloud (:mod:`refpose.mvs.planes`; ``mvs`` settings of the fusion step)."""

    plane_fill: bool = False  # fill the holes of the scene's large planes where the views allow a surface
    plane_min_points: int = 5000  # fused points a plane needs (at 3 cm voxels about 5 m²)
    plane_distance_m: float = 0.04  # a point this close to a plane is on it
    plane_normal_deg: float = 30.0  # ... where its normal is within this of the plane's
    plane_close_m: float = 1.0  # gaps up to twice this in a plane's points are inside its region
    plane_tolerance: float = 0.03  # relative depth by which a confirmed point lies behind a fill point that a view sees through
    plane_max_violations: float = (
        0.1  # a fill point is dropped where more than this fraction of the views that see it see through it
    )
    plane_min_views: int = 2  # ... or where fewer views than this see it
    plane_min_support: int = 1  # ... or where fewer views' own depth maps than this have a depth there (within plane_tolerance)
    plane_max_facades: int = 4  # horizontal plane orientations besides the up direction
    # fill only where the views see a flat image: the median, over the views that see a candidate, of the
    # standard deviation of the grey levels (0..255) in a 7 x 7 window at it, at most this (0: any texture)
    plane_max_texture: float = 0.0
    # fill only where the views agree on the colour: the robust std (1.4826 x MAD) over the views that see a
    # candidate of the chromaticity of the 7 x 7 mean colour there, x 255, at most this (0: no such test)
    plane_max_colour_spread: float = 0.0


STEP_CONFS = {
    "depth": (BackendConf, WorkspaceConf, StereoConf),
    "fuse": (BackendConf, FusionConf, PlaneConf),
    "mesh": (MeshConf,),
    "texture": (TextureConf,),
}


def step_keys(step: str) -> list[str]:
    """The ``mvs`` keys that ``step`` (depth, fuse, mesh) reads."""
    return [k for c in STEP_CONFS[step] for k in c.keys()]


def step_confs(step: str, conf: dict | None) -> tuple:
    """The conf dataclasses of ``step`` (:data:`STEP_CONFS`) from ``mvs`` settings: the step's keys, or
    the whole section (the other steps' keys are theirs); a key of no step is an error."""
    conf = conf or {}
    known = {k for confs in STEP_CONFS.values() for c in confs for k in c.keys()}
    unknown = [k for k in conf if k not in known]
    if unknown:
        raise ConfigError("mvs: " + "; ".join(unknown_key(k, sorted(known)) for k in unknown))
    return tuple(c.from_conf({k: v for k, v in conf.items() if k in c.keys()}) for c in STEP_CONFS[step])
