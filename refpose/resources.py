"""What a job asks a cluster for: memory (``mem_mb``) and wall time (``runtime``, minutes), the rules'
``resources`` (rules/common.smk: ``mem_mb(rule)``, ``runtime(rule)``; the SLURM profile turns them into
``--mem`` and ``--time``; ``threads`` is ``--cpus-per-task``).

The numbers are measured: Snakemake's benchmark files (``benchmarks/<ds>/**/*.tsv``: ``max_rss`` and ``s``)
of a full synthtown run (119 MVS views, 2 M-face mesh, 24 queries of 1600 x 1200, 2 threads on 2 shared
cores) and of a synthtown_tiny run (22 views), at the default settings. Each estimate is the measured
figure scaled with what the job's cost grows with (views, stereo image size, Poisson depth, mesh faces,
query pixels, iterations), times a safety factor (memory x1.5, time x3: shared cores, other nodes), memory
rounded up to 100 MB, time at least ``MIN_RUNTIME`` minutes; on a retry (``attempt`` 2, 3, ...) both grow
``attempt`` times. Rules without a measurement get ``DEFAULT`` (the SLURM profile's default-resources).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

MEM_SAFETY = 1.5
TIME_SAFETY = 3.0
MIN_RUNTIME = 10  # minutes: SLURM schedules short jobs no faster, and a job start costs seconds
DEFAULT = {"mem_mb": 1000, "runtime": 15}  # rules without a measurement (profiles/slurm: default-resources)

# The reference point of every scaled estimate: what the measured runs had.
REF_IMAGE_SIZE = 512  # mvs.max_image_size
REF_POISSON_DEPTH = 11
REF_FACES = 2_000_000
REF_QUERY_PIXELS = 1600 * 1200
REF_ITERATIONS = 5


@dataclass(frozen=True)
class Scale:
    """What a job's cost grows with (rules/common.smk fills it in from the plan and the config)."""

    views: int = 1  # images of the extended model (database, extra day, sequence images)
    image_size: int = REF_IMAGE_SIZE  # mvs.max_image_size
    propagation_passes: int = 1
    poisson_depth: int = REF_POISSON_DEPTH
    faces: int = REF_FACES  # of the mesh a job renders (mvs.max_faces bounds it)
    query_pixels: int = REF_QUERY_PIXELS  # of the query image
    iterations: int = REF_ITERATIONS  # refine.num_iterations
    feature_configs: int = 1  # 2 with a fallback configuration (tried on a failed query)
    draws: int = 50  # uncertainty.draws
    blend_views: int = 1  # mvs.texture_blend_views


def _stereo(s: Scale) -> float:
    return (s.image_size / REF_IMAGE_SIZE) ** 2


def _poisson(s: Scale) -> float:
    return 4.0 ** (s.poisson_depth - REF_POISSON_DEPTH)  # octree nodes near the surface: x4 per level


def _render(s: Scale) -> float:
    return s.query_pixels / REF_QUERY_PIXELS


# rule -> (memory MB, seconds) as functions of Scale; each line cites its measurement.
MODELS = {
    # synthesize_scene: default preset 2477 MB, 172 s on one process; 4330 MB, 216 s on the rule's 2 (each
    # render process holds its own town: about 2.2 GB more per process beyond the first)
    "synthesize_scene": (lambda s: 4400, lambda s: 220),
    # sfm_base: 82 database images 585 MB, 185 s; tiny (16) 308 MB, 15 s; with the final adjustment
    # (docs/sfm.md) 451 MB, 265 s on a shared machine (keypoints 33 s, bundle adjustment 19 s)
    "sfm_base": (lambda s: 300 + 3.5 * s.views, lambda s: 3.0 * s.views),
    # sfm_extend: 128 model images 593 MB, 182 s; tiny 309 MB, 11 s; with the final adjustment 572 MB,
    # 384 s on a machine shared with the test suite (keypoints 96 s, bundle adjustment 51 s)
    "sfm_extend": (lambda s: 300 + 2.5 * s.views, lambda s: 2.5 * s.views),
    # mvs_depth at 512 px: 119 views 710 MB, 562 s (4.7 s/view); tiny 22 views 654 MB, 136 s (6.2 s/view)
    "mvs_depth": (
        lambda s: 650 * _stereo(s) + 0.6 * s.views,
        lambda s: 6.2 * s.views * _stereo(s) * s.propagation_passes,
    ),
    # mvs_fuse at 512 px: 119 views 3623 MB, 270 s; tiny 22 views 1119 MB, 77 s
    "mvs_fuse": (lambda s: 600 + 25 * s.views * _stereo(s), lambda s: 3.5 * s.views * _stereo(s)),
    # mvs_mesh at Poisson depth 11: synthtown 3271 MB, 248 s; tiny 2796 MB, 359 s
    "mvs_mesh": (lambda s: 400 + 3000 * _poisson(s), lambda s: 360 * _poisson(s)),
    # refine_query, 2 M faces, 1600 x 1200, 5 iterations, xfeat: 2533 MB, 57 s (median 16 s)
    "refine_query": (
        lambda s: 900 + 800 * s.faces / REF_FACES + 800 * _render(s),
        lambda s: 10 + 9.5 * s.iterations * s.feature_configs * _render(s),
    ),
    # refine_compare (aliked+lightglue, the same mesh and queries): 2853 MB, 125 s
    "refine_compare": (
        lambda s: 1200 + 800 * s.faces / REF_FACES + 800 * _render(s),
        lambda s: 10 + 23 * s.iterations * _render(s),
    ),
    # sensitivity_cell: 1618 MB, 210 s
    "sensitivity_cell": (lambda s: 900 + 800 * s.faces / REF_FACES, lambda s: 210),
    # baseline_learned_model: 128 model images 769 MB, 56 s
    "baseline_learned_model": (lambda s: 500 + 2 * s.views, lambda s: 0.45 * s.views),
    # baseline_query: sift 881 MB, 17 s; learned 689 MB, 13 s
    "baseline_query": (lambda s: 900, lambda s: 17),
    # uncertainty_query, 4 fractions x 50 draws: 217 MB, 12 s
    "uncertainty_query": (lambda s: 300, lambda s: 12 * s.draws / 50),
    # mesh_texture (mvs.texture), 2 M faces, 119 views of 1600 x 1200: 1276 MB, 57 s CPU (bake only); the views'
    # pose sigmas (texture_pose_sigma_m) 9 CPU-s for 119 views; 3 views blended (texture_blend_views) 2179 MB, 118 CPU-s
    "mesh_texture": (
        lambda s: 600 + (1000 + 450 * min(s.blend_views - 1, 2)) * s.faces / REF_FACES,
        lambda s: 20 + (60 + 22 * (s.blend_views - 1)) * s.faces / REF_FACES + 0.08 * s.views,
    ),
    # mesh_tiles (refine.tiles), 2 M faces into 16 tiles of 20 m: 561 MB, 13 s
    "mesh_tiles": (lambda s: 300 + 300 * s.faces / REF_FACES, lambda s: 13 * s.faces / REF_FACES),
    # gt_mesh: 734 MB, 16 s; scene_difficulty: 523 MB, 8.5 s
    "gt_mesh": (lambda s: 400 + 300 * s.faces / REF_FACES, lambda s: 16),
    # gt_refine (both meshes ray cast at each query's true pose, 24 queries): 977 MB, 4 s CPU per 1600 x 1200 query
    "gt_refine": (lambda s: 500 + 500 * s.faces / REF_FACES, lambda s: 10 + 4 * 24 * _render(s)),
    "scene_difficulty": (lambda s: 600, lambda s: 9),
}


def estimate(rule: str, scale: Scale | None = None, attempt: int = 1) -> dict:
    """``{"mem_mb": ..., "runtime": ...}`` (MB, minutes) that a job of ``rule`` asks for."""
    if rule not in MODELS:
        return {k: v * attempt for k, v in DEFAULT.items()}
    mem, seconds = MODELS[rule]
    s = scale or Scale()
    mem_mb = math.ceil(MEM_SAFETY * mem(s) / 100) * 100
    runtime = max(MIN_RUNTIME, math.ceil(TIME_SAFETY * seconds(s) / 60))
    return {"mem_mb": int(mem_mb * attempt), "runtime": int(runtime * attempt)}
