# Configuration checks and input functions shared by all rules.
import sys
from pathlib import Path

sys.path.insert(0, str(Path(workflow.basedir)))  # the refpose package, also without installing it

from snakemake.exceptions import WorkflowError
from snakemake.utils import validate

from refpose.config import check_config
from refpose.errors import ConfigError
from refpose.names import from_wildcard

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


LIST_FILES = {"queries": "queries_with_intrinsics.txt", "db": "db_images.txt", "db_intrinsics": "db_intrinsics.txt",
              "extra": "extra_day_images.txt", "sequences": "sequences.txt", "pairs": "day_night_pairs.txt",
              "initial": "initial_poses.txt", "scale_reference": "scale_reference.txt"}


def dataset_files(ds, *keys):
    """The input files of a dataset that a rule depends on: ``images/`` and the list files named by
    ``keys`` (LIST_FILES; all of them when none is named), plus ``base_model/`` where it is asked for and
    present. Each rule names only the lists it reads, so that adding a query to the query lists does not
    re-run the SfM or the mesh. Synthetic datasets: made by synthesize_scene; others: expected on disk."""
    root = dataset_dir(ds)
    lists = [k for k in (keys or LIST_FILES) if k in LIST_FILES]
    if is_synthetic(ds):
        return {"images": f"{root}/images", "scene": f"{root}/scene.json",
                **{k: f"{root}/{LIST_FILES[k]}" for k in lists}}
    if not Path(root).is_dir():
        raise WorkflowError(f"dataset '{ds}': folder {root}/ not found (see the input layout in DESIGN.md / README.md)")
    files = {"images": f"{root}/images"}
    files.update({k: f"{root}/{LIST_FILES[k]}" for k in lists if Path(root, LIST_FILES[k]).exists()})
    if ("base_model" in keys or not keys) and Path(root, "base_model").is_dir():
        files["base_model"] = f"{root}/base_model"
    return files


def has_pairs(ds):
    return is_synthetic(ds) or Path(dataset_dir(ds), "day_night_pairs.txt").exists()


def mvs_params(step):
    """The mvs settings one step uses (refpose.mvs.pipeline.STEP_CONFS): changing a meshing setting does
    not recompute depth maps."""
    from refpose.mvs.pipeline import step_keys

    keys = step_keys(step)
    return {k: v for k, v in config["mvs"].items() if k in keys}


def has_ground_truth(ds):
    return is_synthetic(ds) or Path(dataset_dir(ds), "ground_truth", "poses.txt").exists()


REFINE_FIGURE_CATEGORY = "Refinement"


def _read_cached(path, reader, _cache={}):
    """``reader(path)``, re-read only when the file's modification time changes (input functions run per job)."""
    p = Path(path)
    key = (str(p), reader.__name__)
    mtime = p.stat().st_mtime_ns
    hit = _cache.get(key)
    if hit is None or hit[0] != mtime:
        _cache[key] = hit = (mtime, reader(p))
    return hit[1]


def refine_queries(ds):
    """All night queries of ``ds`` (queries_with_intrinsics.txt), once checkpoint initial_poses is done."""
    from refpose import io

    checkpoints.initial_poses.get(ds=ds)
    return list(_read_cached(f"{dataset_dir(ds)}/queries_with_intrinsics.txt", io.read_cameras))


def refine_outputs(ds):
    """The per-query records (refine/<query>.json) of all night queries."""
    from refpose.names import to_wildcard

    return [f"results/{ds}/refine/{to_wildcard(q)}.json" for q in refine_queries(ds)]


def query_spec(w):
    """What one query's job needs, passed as params (not input files), so that adding a query to the
    lists re-runs only that query's job: its camera, its initial pose (or None) and the pose's source."""
    import json

    from refpose import io

    name = from_wildcard(w.query)
    out = checkpoints.initial_poses.get(ds=w.ds).output
    cam = _read_cached(f"{dataset_dir(w.ds)}/queries_with_intrinsics.txt", io.read_cameras)[name]
    pose = _read_cached(out.poses, io.read_poses).get(name)
    rep = _read_cached(out.report, lambda p: json.loads(Path(p).read_text()))
    source = rep["source"].get(name) or "none: " + rep.get("skipped", {}).get(name, "not in the query list")
    return {"camera": {"model": cam.model.name, "width": cam.width, "height": cam.height,
                       "params": [float(v) for v in cam.params]},
            "initial": None if pose is None else pose.to_record(center=False),
            "source": source}


def all_targets(ds):
    r = f"results/{ds}"
    t = [f"{r}/dataset_check.json", f"{r}/sfm/base_report.json", f"{r}/sfm/extended_report.json",
         f"{r}/sfm/stats.json", f"{r}/initial_poses.txt", f"{r}/mesh/stats.json", f"{r}/refined_poses.txt"]
    if has_pairs(ds):
        t.append(f"{r}/scene/difficulty.json")
    if is_synthetic(ds):
        t.append(f"{dataset_dir(ds)}/preview.jpg")
    if has_ground_truth(ds):
        t += [f"{r}/gt/sfm.json", f"{r}/gt/mesh.json", f"{r}/gt/refine.json"]
    return t
