"""Per-query iterative pose refinement by view synthesis (Sect. 3 of the paper).

Each iteration renders the mesh at the current pose, extracts features on the rendering, matches
them with the real image's features (extracted once per query), lifts the rendered keypoints to 3D
through the rendered depth, and estimates a new pose with LO-RANSAC + P3P and non-linear refinement
(pycolmap). A pose is accepted with more than ``min_effective_inliers`` effective inliers (at most one
inlier per ``cell_px`` × ``cell_px`` cell of the real image). After the loop one more rendering at the
final pose gives the verification matches that the figure draws.

``conf``: the settings; ``geometry``: effective inliers, lifting, the pose solver; ``loop``: the
iterations of one query (Refiner); ``job``: one query's Snakemake job (run_query) with its failure
handling; ``collect``: the per-query results gathered. Progress goes to the ``refpose.refine.*``
loggers (see refpose.log)."""

from .collect import check_some_accepted, collect
from .conf import RefineConf, conf_dict
from .geometry import effective_inliers, lift, reprojection_errors, solve_pose
from .job import INLIER_COLUMNS, batch_file_names, make_refiner, not_refined, query_job, run_batch, run_query, write_query_outputs
from .loop import Correspondences, Kept, Refiner, RefineResult

__all__ = [
    "RefineConf",
    "conf_dict",
    "effective_inliers",
    "lift",
    "solve_pose",
    "reprojection_errors",
    "Correspondences",
    "Kept",
    "Refiner",
    "RefineResult",
    "INLIER_COLUMNS",
    "run_query",
    "query_job",
    "run_batch",
    "batch_file_names",
    "write_query_outputs",
    "not_refined",
    "make_refiner",
    "collect",
    "check_some_accepted",
]
