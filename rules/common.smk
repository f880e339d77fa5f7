# Configuration checks and input functions shared by all rules.
import sys
from pathlib import Path

sys.path.insert(0, str(Path(workflow.basedir)))  # the refpose package, also without installing it

from snakemake.exceptions import WorkflowError
from snakemake.utils import validate

from refpose.config import check_config
from refpose.errors import ConfigError

_SCHEMA = Path(workflow.basedir) / "schemas" / "config.schema.yaml"
try:
    check_config(config, _SCHEMA)  # messages that name the key and suggest a spelling
except ConfigError as e:
    raise WorkflowError(f"{e}\n(config files: {', '.join(map(str, workflow.configfiles)) or 'none'}; schema: {_SCHEMA})")
validate(config, str(_SCHEMA))  # fills in defaults

DS = config["dataset"]
SYNTHETIC = [name for name, d in config["datasets"].items() if d and "synthetic" in d]


wildcard_constraints:
    ds="[A-Za-z0-9][A-Za-z0-9_.-]*",


def dataset_dir(ds):
    return f"data/{ds}"


def is_synthetic(ds):
    return ds in SYNTHETIC


def synthetic_params(ds):
    return config["datasets"][ds]["synthetic"]


def dataset_files(ds):
    """The input files of a dataset that rules depend on: made by synthesize_scene for synthetic
    datasets, expected on disk otherwise."""
    root = dataset_dir(ds)
    if is_synthetic(ds):
        return {"queries": f"{root}/queries_with_intrinsics.txt", "db": f"{root}/db_images.txt",
                "images": f"{root}/images", "scene": f"{root}/scene.json"}
    if not Path(root).is_dir():
        raise WorkflowError(f"dataset '{ds}': folder {root}/ not found (see the input layout in DESIGN.md / README.md)")
    files = {"queries": f"{root}/queries_with_intrinsics.txt", "images": f"{root}/images"}
    for k, name in (("db", "db_images.txt"),):
        if Path(root, name).exists():
            files[k] = f"{root}/{name}"
    return files


def has_pairs(ds):
    return is_synthetic(ds) or Path(dataset_dir(ds), "day_night_pairs.txt").exists()


MVS_KEYS = {
    "depth": ["backend", "max_image_size", "num_sources", "coarse_planes", "fine_steps", "cost", "ncc_window",
              "census_radius", "best_k", "max_cost", "num_threads"],
    "fuse": ["backend", "min_consistent", "max_rel_depth", "max_reproj_px", "voxel"],
    "mesh": ["poisson_depth", "density_quantile", "trim_distance", "max_faces"],
}


def mvs_params(step):
    """The mvs settings one step uses: changing a meshing setting does not recompute depth maps."""
    return {k: v for k, v in config["mvs"].items() if k in MVS_KEYS[step]}


def has_ground_truth(ds):
    return is_synthetic(ds) or Path(dataset_dir(ds), "ground_truth", "poses.txt").exists()


def all_targets(ds):
    r = f"results/{ds}"
    t = [f"{r}/dataset_check.json", f"{r}/sfm/base_report.json", f"{r}/sfm/extended_report.json",
         f"{r}/sfm/stats.json", f"{r}/initial_poses.txt", f"{r}/mesh/stats.json"]
    if has_pairs(ds):
        t.append(f"{r}/scene/difficulty.json")
    if is_synthetic(ds):
        t.append(f"{dataset_dir(ds)}/preview.jpg")
    if has_ground_truth(ds):
        t += [f"{r}/gt/sfm.json", f"{r}/gt/mesh.json"]
    return t
