# Configuration checks, the dataset's plan and the input functions shared by all rules.
# Every file a job reads is an input of its rule (tests/test_workflow.py runs the tiny workflow with every
# job in a shadow directory that holds only its declared inputs: REFPOSE_SHADOW=minimal).
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(workflow.basedir)))  # the refpose package, also without installing it

from snakemake.exceptions import WorkflowError
from snakemake.utils import validate

from refpose.config import check_config, load_schema, typed_cli_values
from refpose.dataset import BASE_MODEL, IMAGES, LIST_FILES
from refpose.errors import ConfigError, RefposeError
from refpose.evaluate.conf import EvaluateConf
from refpose.features.d2net import check_settings as check_d2net_settings
from refpose.names import from_wildcard, to_wildcard
from refpose.plan import plan_dataset, plan_names
from refpose.uncertainty import check_settings as check_uncertainty_settings

_SCHEMA = Path(workflow.basedir) / "schemas" / "config.schema.yaml"
config.update(typed_cli_values(config, load_schema(_SCHEMA)))  # --config 'sfm={max_num_features: 8192}'
try:
    check_config(config, _SCHEMA)  # messages that name the key and suggest a spelling
except ConfigError as e:
    raise WorkflowError(f"{e}\n(config files: {', '.join(map(str, workflow.configfiles)) or 'none'}; schema: {_SCHEMA})")
validate(config, str(_SCHEMA))  # fills in defaults
try:  # settings that would fail only late in the run: D2-Net without its weights file, unpaired twin noise levels
    check_d2net_settings(config["refine"], config["baselines"], config["uncertainty"])
    check_uncertainty_settings(config["uncertainty"], config["refine"])
    EvaluateConf.from_conf(config["evaluate"])
except ConfigError as e:
    raise WorkflowError(f"invalid configuration: {e}")

DS = config["dataset"]
SYNTHETIC = [name for name, d in config["datasets"].items() if d and "synthetic" in d]
# "minimal" in the tests: each job runs in a shadow directory holding only its declared inputs
SHADOW = os.environ.get("REFPOSE_SHADOW") or None
# The chain from the SfM to the textured mesh is the run's critical path: every refinement waits for it.
# Snakemake starts ready jobs of higher priority first, so the per-query jobs that are ready before it
# ends (initial poses, SIFT baselines) take the cores the chain leaves free instead of delaying it.
CHAIN_PRIORITY = 10


wildcard_constraints:
    ds="[A-Za-z0-9][A-Za-z0-9_.-]*",


def dataset_dir(ds):
    return f"data/{ds}"


def is_synthetic(ds):
    return ds in SYNTHETIC


def reproducible(ds):
    """Whether ``ds``'s run is reproducible (config ``reproducible``; refpose.reproducible)."""
    from refpose.reproducible import resolve

    return resolve(config["reproducible"], is_synthetic(ds))


def synthetic_params(ds):
    return config["datasets"][ds]["synthetic"]


_PLANS = {}


def plan(ds):
    """What the DAG knows of ``ds`` (refpose.plan): from its lists, or for a synthetic dataset the query
    names of its preset (its jobs read the generated lists, which they declare)."""
    if ds not in _PLANS:
        if is_synthetic(ds):
            from refpose.synthetic.town import query_names

            p = synthetic_params(ds)  # the schema filled in the defaults
            _PLANS[ds] = plan_names(query_names(p["preset"], p.get("overrides")))
        else:
            root = dataset_dir(ds)
            if not Path(root).is_dir():
                raise WorkflowError(f"dataset '{ds}': folder {root}/ not found (see the input layout in DESIGN.md / README.md)")
            try:
                _PLANS[ds] = plan_dataset(root, allow_symlinks=config["datasets"][ds]["allow_symlinks"])
            except RefposeError as e:
                raise WorkflowError(f"dataset '{ds}': {e}")
    return _PLANS[ds]


def list_files(ds, *keys):
    """{key: path} of the list files ``keys`` (refpose.dataset.LIST_FILES) that the dataset has
    (a synthetic dataset: all of them, made by synthesize_scene)."""
    root = dataset_dir(ds)
    return {k: f"{root}/{LIST_FILES[k]}" for k in keys if is_synthetic(ds) or Path(root, LIST_FILES[k]).exists()}


def base_model(ds):
    p = f"{dataset_dir(ds)}/{BASE_MODEL}"
    return {"base_model": p} if not is_synthetic(ds) and Path(p).is_dir() else {}


def image_root(ds):
    return f"{dataset_dir(ds)}/{IMAGES}"


def image_files(ds, names):
    """The image files ``names`` as a job's inputs, those that exist (a missing one is the job's own
    error, with its list's line, or one query's failure; once it appears the job re-runs: its input set
    changed). A synthetic dataset's images are one folder, the generator's output."""
    if is_synthetic(ds):
        return {"images": image_root(ds)}
    return {"images": [f for f in (f"{image_root(ds)}/{n}" for n in sorted(set(names))) if Path(f).is_file()]}


def model_images(ds, names):
    """The image inputs of a job that reads the model's images ``names`` (of the database, extra day and
    sequence lists); a given base_model/ without db_images.txt: the images folder (the job reads the
    model's names)."""
    if not is_synthetic(ds) and not plan(ds).db:
        return {"images": image_root(ds)}
    return image_files(ds, names)


def query_image(w):
    return image_files(w.ds, [from_wildcard(w.query)])


def has_pairs(ds):
    return is_synthetic(ds) or Path(dataset_dir(ds), LIST_FILES["pairs"]).exists()


def has_ground_truth(ds):
    return is_synthetic(ds) or Path(dataset_dir(ds), "ground_truth", "poses.txt").exists()


def ground_truth_mesh(ds):
    """{"gt_mesh": path} where the dataset has its true surface (ground_truth/mesh.ply; a synthetic one
    always does)."""
    p = f"{dataset_dir(ds)}/ground_truth/mesh.ply"
    return {"gt_mesh": p} if is_synthetic(ds) or Path(p).exists() else {}


def ground_truth_extra(ds, key):
    """{key: path} of an optional ground-truth file (ground_truth/<key>.json: images, surface_classes)
    where the dataset has it (a synthetic one always does)."""
    p = f"{dataset_dir(ds)}/ground_truth/{key}.json"
    return {key: p} if is_synthetic(ds) or Path(p).exists() else {}


def mvs_params(step):
    """The mvs settings one step uses (refpose.mvs.conf.STEP_CONFS): changing a meshing setting does
    not recompute depth maps."""
    from refpose.mvs.conf import step_keys  # no pycolmap while the DAG is built

    keys = step_keys(step)
    return {k: v for k, v in config["mvs"].items() if k in keys}


# --- what a job asks a cluster for (refpose.resources: the measurements and the formulas) -------------


_SIZED = {}


def _sized_plan(ds):
    """The dataset's plan with its lists: a synthetic dataset's once it is generated (its DAG plan knows
    the query names only)."""
    if ds not in _SIZED:
        p = plan(ds)
        if not p.from_lists and Path(dataset_dir(ds), LIST_FILES["queries"]).is_file():
            try:
                p = plan_dataset(dataset_dir(ds))
            except RefposeError:
                pass  # the jobs themselves report a broken list
        _SIZED[ds] = p
    return _SIZED[ds]


def job_scale(rule, w):
    """What ``rule``'s job's cost grows with (refpose.resources.Scale), from the plan and the config."""
    from refpose.resources import REF_QUERY_PIXELS, Scale

    p, mvs, refine = _sized_plan(w.ds), config["mvs"], config["refine"]
    views = len(p.db) if rule == "sfm_base" else len(p.model_images)
    pixels = REF_QUERY_PIXELS
    q = p.queries.get(from_wildcard(w.query)) if "query" in w.keys() else None
    if q is not None and q.camera:
        pixels = q.camera["width"] * q.camera["height"]
    return Scale(
        views=views or 100,  # not known (a given base_model/ without lists, a synthetic dataset not generated yet)
        image_size=mvs["max_image_size"],
        propagation_passes=mvs["propagation_passes"] if mvs["propagation"] else 1,
        poisson_depth=mvs["poisson_depth"],
        faces=mvs["max_faces"],
        query_pixels=pixels,
        iterations=refine["num_iterations"],
        feature_configs=2 if refine["fallback_features"] else 1,
        draws=config["uncertainty"]["draws"],
        blend_views=mvs["texture_blend_views"],
    )


def mem_mb(rule):
    """The ``mem_mb`` resource of ``rule``'s jobs (refpose.resources.estimate; x attempt on a retry)."""
    from refpose.resources import estimate

    return lambda wildcards, attempt: estimate(rule, job_scale(rule, wildcards), attempt)["mem_mb"]


def runtime(rule):
    """The ``runtime`` resource (minutes) of ``rule``'s jobs."""
    from refpose.resources import estimate

    return lambda wildcards, attempt: estimate(rule, job_scale(rule, wildcards), attempt)["runtime"]


# --- refinement in batches (refpose.scale) -------------------------------------------------------

from refpose.scale import ScaleConf, batches
from refpose.scale import refine_settings as _without_scale_keys

SCALE = ScaleConf.from_conf(config["refine"])


def refine_settings():
    """The refine settings a refinement's result depends on (the rules' params): without
    group_size and the tile settings (refpose.scale.ScaleConf)."""
    return _without_scale_keys(config["refine"])


def query_batches(ds):
    """{batch id: its query wildcards} (refine.group_size queries a batch, in the plan's order)."""
    return batches(query_wildcards(ds), SCALE.group_size)


def batch_queries(w):
    b = query_batches(w.ds)
    if w.batch not in b:
        raise WorkflowError(f"dataset '{w.ds}' has no refinement batch {w.batch!r} (batches: {', '.join(b)})")
    return b[w.batch]


def batch_of(w, folder):
    """results/<ds>/<folder>/<batch>: the folder of the batch holding query ``w.query``. A name that is no
    query's (another rule's file that the copy rule's pattern also matches, e.g. the learned model's
    baselines/learned/report.json) gets a folder that nothing writes: that rule then is no candidate,
    and a target of no query fails with this name among its missing inputs."""
    for b, qs in query_batches(w.ds).items():
        if w.query in qs:
            return f"results/{w.ds}/{folder}/{b}"
    return f"results/{w.ds}/{folder}/no-batch-holds-query-{w.query}"


def query_batch(w):
    """The folder of the batch that refines query ``w.query`` (rule refine_batch)."""
    return batch_of(w, "refine_batches")


def compare_query_batch(w):
    """The folder of the batch that refines query ``w.query`` with the comparison features (rule compare_batch)."""
    return batch_of(w, "compare/refine_batches")


def texture_on():
    return bool(config["mvs"]["texture"])


def render_mesh(w):
    """{"mesh": the mesh the renderings draw}: with mvs.texture the textured mesh (rule mesh_texture,
    its texture.png beside it), else the vertex-coloured mesh.ply."""
    if texture_on():
        return {
            "mesh": rules.mesh_texture.output.mesh.format(ds=w.ds),
            "texture": rules.mesh_texture.output.texture.format(ds=w.ds),
        }
    return {"mesh": f"results/{w.ds}/mesh/mesh.ply"}


def refine_mesh(w):
    """What a refinement job renders: the mesh (:func:`render_mesh`), or with refine.tiles its tiles'
    folder (rule mesh_tiles cuts that mesh, textured with mvs.texture)."""
    if SCALE.tiles:
        return {"tiles": f"results/{w.ds}/mesh/tiles"}
    return render_mesh(w)


def tile_settings():
    """The tile settings a refinement job's renderer takes (None: the whole mesh)."""
    return SCALE.tile_settings()


def batch_inputs(w):
    """A batch's query images and initial-pose records (in the batch's order)."""
    qs = batch_queries(w)
    return {
        **image_files(w.ds, [from_wildcard(q) for q in qs]),
        "initial": batch_files(w, "results/{ds}/initial/{query}.json"),
    }


def batch_images(w):
    """The image paths of batch ``w.batch``'s queries, in its order (a param, as one query's ``image``:
    a missing or broken image fails its query only)."""
    return [f"{image_root(w.ds)}/{from_wildcard(q)}" for q in batch_queries(w)]


def batch_files(w, pattern):
    """``pattern`` (with {ds} and {query}) for each query of batch ``w.batch``, in the batch's order."""
    return [pattern.format(ds=w.ds, query=q) for q in batch_queries(w)]


def batch_runtime(rule="refine_query"):
    """A batch's ``runtime``: that of one query's job of ``rule`` times its queries."""
    from refpose.resources import estimate

    return (
        lambda wildcards, attempt: len(batch_queries(wildcards)) * estimate(rule, job_scale(rule, wildcards), attempt)["runtime"]
    )


def all_queries_runtime(rule="refine_query"):
    """The ``runtime`` of a job that refines every query of the dataset once (rule gt_floor)."""
    from refpose.resources import estimate

    return (
        lambda wildcards, attempt: len(query_wildcards(wildcards.ds))
        * estimate(rule, job_scale(rule, wildcards), attempt)["runtime"]
    )


REFINE_FIGURE_CATEGORY = "Refinement"
BASELINE_FIGURE_CATEGORY = "Registration baselines"
EVALUATION_FIGURE_CATEGORY = "Evaluation"


# --- per query: the static DAG ------------------------------------------------------------------


def query_wildcards(ds):
    return [to_wildcard(q) for q in plan(ds).queries]


def per_query(ds, pattern):
    """``pattern`` (with ``{ds}`` and ``{query}``) for every night query of the dataset."""
    return [pattern.format(ds=ds, query=q) for q in query_wildcards(ds)]


def query_plan(w):
    return plan(w.ds).queries[from_wildcard(w.query)]


def initial_spec(w):
    """One query's own lines (camera, given pose, day photo) as params: editing them re-runs that query
    only. None for a synthetic dataset, whose job reads the lists (inputs)."""
    p = plan(w.ds)
    return query_plan(w).spec() if p.from_lists else None


def initial_inputs(w):
    """The extended model (where its day photo may be registered), or the day photo's own localization
    when the photo is not in the model's lists (and is needed: no given pose, or the day photo is preferred);
    a synthetic dataset's lists."""
    p = plan(w.ds)
    out = {"extended": f"results/{w.ds}/sfm/extended"}
    if not p.from_lists:
        return {**out, **list_files(w.ds, "queries", "pairs", "initial")}
    loc = localization(w.ds, query_plan(w))
    return {**out, "localized": loc} if loc else out


def localization(ds, q):
    """The localization record of query ``q``'s day photo where its initial pose needs one (the photo is
    not in the model's lists, and there is no given pose or the day photo is preferred); else None."""
    needed = q.day and (q.given is None or config["initial"]["prefer"] == "day_photo")
    if needed and q.day not in plan(ds).model_images:
        return f"results/{ds}/localize/{to_wildcard(q.day)}.json"
    return None


def baseline_sources(w):
    """What a baseline job of method ``w.method`` reads besides its queries: the model the candidates are
    chosen in, and the method's features and 3D points (SIFT: the SfM database; learned: the
    re-triangulated model)."""
    b = f"results/{w.ds}/baselines"
    if w.method == "sift":
        return {"model": f"{b}/model", "database": f"results/{w.ds}/sfm/work_extended/database.db"}
    return {"model": f"{b}/model", "learned": f"{b}/learned/model", "features": f"{b}/learned/features.npz"}


def baseline_inputs(w):
    """What one query's baseline job reads: :func:`baseline_sources` and the query's initial-pose record."""
    return {**baseline_sources(w), "initial": f"results/{w.ds}/initial/{w.query}.json"}


def baseline_sfm(w):
    """The SfM settings a baseline job of method ``w.method`` reads (SIFT's extraction; none for learned)."""
    return config["sfm"] if w.method == "sift" else None


def baseline_d2net_weights(w):
    """The D2-Net weights setting a baseline job of method ``w.method`` reads (learned only)."""
    return config["refine"]["d2net_weights"] if w.method == "learned" else None


def baseline_conf(job):
    """The baselines settings that ``job`` (sift, learned, learned_model) reads, its learned features
    resolved (None: the refinement's)."""
    from refpose.baselines.conf import resolve

    return resolve(config["baselines"], config["refine"], job)


def refine_acceptance():
    """The refine settings the baseline registrations and the uncertainty share: how a pose is solved and
    accepted (a change of the others re-runs neither)."""
    from refpose.baselines.conf import acceptance_settings

    return acceptance_settings(config["refine"])


def compare_features():
    """The second feature configuration every query is refined with (uncertainty.compare_features), or None."""
    return config["uncertainty"]["compare_features"]


def compare_refine_settings():
    """The refine settings of the comparison refinement: the refinement's, with the second features and
    no fallback (a pure second configuration)."""
    return {**refine_settings(), "features": compare_features(), "fallback_features": None}


def compare_record(w):
    """The comparison refinement's record as an input of the query's uncertainty job, when there is one."""
    if not compare_features():
        return {}
    return {"compare": str(rules.refine_compare.output.json).format(ds=w.ds, query=w.query)}


def invsfm_on():
    """refine.views names the invSfM rendering: rule invsfm_train runs and the refinements read its weights."""
    return "invsfm" in config["refine"]["views"]


def invsfm_inputs(w):
    """What a refinement job reads for its invSfM view (none with the mesh view alone): the trained
    weights, the reference model's points and the SfM database holding their SIFT descriptors."""
    if not invsfm_on():
        return {}
    return {
        "invsfm_weights": str(rules.invsfm_train.output.weights).format(ds=w.ds),
        "reference": f"results/{w.ds}/sfm/reference",
        "database": f"results/{w.ds}/sfm/work_extended/database.db",
    }


def invsfm_settings():
    """The invsfm settings a refinement job uses (None without the invSfM view: changing them re-runs nothing)."""
    return config["invsfm"] if invsfm_on() else None


def uncertainty_settings():
    """The uncertainty settings the per-query estimates depend on (choosing another reported estimate
    re-runs only the table)."""
    from refpose.uncertainty import ESTIMATION_KEYS

    return {k: v for k, v in config["uncertainty"].items() if k in ESTIMATION_KEYS}


def sensitivity_conf():
    from refpose.sensitivity import SensitivityConf

    return SensitivityConf.from_conf(config["sensitivity"])


def sensitivity_queries(ds):
    from refpose.sensitivity import choose_queries

    return [to_wildcard(q) for q in choose_queries(plan(ds).queries, sensitivity_conf())]


def sensitivity_cells(w):
    """Every cell record of the sensitivity grid (rules/sensitivity.smk) of dataset ``w.ds``."""
    from refpose.sensitivity import cells

    return [f"results/{w.ds}/sensitivity/{q}/{c}.json" for q in sensitivity_queries(w.ds) for c in cells(sensitivity_conf())]


def sensitivity_settings():
    """The sensitivity section without the keys that only spread the cells over jobs."""
    from refpose.sensitivity import cell_settings

    return cell_settings(config["sensitivity"])


def sensitivity_batches(ds, query):
    """{batch id: its cells} of one query's grid: sensitivity.cells_per_job cells a batch."""
    from refpose.sensitivity import cells

    conf = sensitivity_conf()
    return batches(cells(conf), conf.cells_per_job)


def sensitivity_batch_cells(w):
    b = sensitivity_batches(w.ds, w.query)
    if w.batch not in b:
        raise WorkflowError(f"the sensitivity grid has no batch {w.batch!r} (batches: {', '.join(b)})")
    return b[w.batch]


def sensitivity_cell_batch(w):
    """The folder of the batch that runs cell ``w.cell`` of query ``w.query`` (rule sensitivity_batch)."""
    for b, cs in sensitivity_batches(w.ds, w.query).items():
        if w.cell in cs:
            return f"results/{w.ds}/sensitivity_batches/{w.query}/{b}"
    raise WorkflowError(f"the sensitivity grid has no cell {w.cell!r}")


def sensitivity_reference(w):
    """The pose the starts are drawn around: the truth where the dataset has it, else the refined pose."""
    if has_ground_truth(w.ds):
        return {"truth": f"{dataset_dir(w.ds)}/ground_truth/poses.txt"}
    return {"refined": f"results/{w.ds}/refine/{w.query}.json"}


def camera_lists(ds, names):
    """How a job gets the known cameras of the images ``names``: a synthetic dataset's db_intrinsics.txt as
    an input; for a dataset on disk those images' own lines as params (``camera_params``), so that a line
    for another image (a new day photo's) does not re-run the SfM."""
    return list_files(ds, "db_intrinsics") if is_synthetic(ds) else {}


def camera_params(ds, names):
    if is_synthetic(ds):
        return None
    cams = plan(ds).day_cameras
    return {n: cams[n] for n in sorted(set(names)) if n in cams}


def day_camera(w):
    """The day photo's line of db_intrinsics.txt (None: guessed from the image)."""
    return plan(w.ds).day_cameras.get(from_wildcard(w.image))


# --- evaluation (rules/evaluate.smk) ------------------------------------------------------------


def evaluate_conf():
    return config["evaluate"]


def submissions():
    """config evaluate.submissions: label -> pose file (relative to the working directory)."""
    return dict(evaluate_conf()["submissions"])


def twin_rows(ds):
    """The Table-1 twin's methods that are pose files, label -> path (the noisy truths are made in the job)."""
    rows = {
        "SIFT": f"results/{ds}/baselines/sift_poses.txt",
        "learned": f"results/{ds}/baselines/learned_poses.txt",
        "initial poses": f"results/{ds}/initial_poses.txt",
    }
    if compare_features():  # the refinement with the second feature configuration
        rows[f"refined ({compare_features()})"] = str(rules.compare_poses.output.poses).format(ds=ds)
    return rows


def dcre_batch_inputs(w):
    """A DCRE batch's initial-pose records (each query's camera) and its reference poses (w.ref): the
    refinement records, the initial ones or the true poses."""
    initial = batch_files(w, "results/{ds}/initial/{query}.json")
    if w.ref == "truth":
        return {"initial": initial, "gt_poses": f"data/{w.ds}/ground_truth/poses.txt"}
    return {"initial": initial, "pose": batch_files(w, "results/{ds}/refine/{query}.json") if w.ref == "refined" else initial}


def twin_pose_input(w):
    """The reference pose a twin DCRE job renders at: the truth, or the initial pose (initial/<query>.json)."""
    if w.ref == "truth":
        return {"gt_poses": f"data/{w.ds}/ground_truth/poses.txt"}
    return {"pose": f"results/{w.ds}/initial/{w.query}.json"}


# --- packaging (rules/package.smk) -------------------------------------------------------------

from refpose.package.review import REVIEW_FILE
from refpose.package.schema import MANIFEST, PUBLIC_DB_IMAGES, PUBLIC_MODEL, PUBLIC_MODEL_TEXT
from refpose.package.schema import PUBLIC_QUERIES, PUBLIC_THRESHOLDS, TABLES
from refpose.package import export

PACKAGE = "results/{ds}/dataset"


def package_tables(*names):
    """{table: its path in the packaged dataset} (refpose.package.schema.TABLES: the file names' one home)."""
    return {t: f"{PACKAGE}/{TABLES[t][0]}" for t in names}


def package_inputs(w):
    """What packaging reads: every query's records, the uncertainty table, the reference model; the
    review file and the previous release where there are."""
    ds = w.ds
    out = {
        "refine": per_query(ds, "results/{ds}/refine/{query}.json"),
        "inliers": per_query(ds, "results/{ds}/refine/{query}_inliers.parquet"),
        "initial": per_query(ds, "results/{ds}/initial/{query}.json"),
        "sift": per_query(ds, "results/{ds}/baselines/sift/{query}.json"),
        "learned": per_query(ds, "results/{ds}/baselines/learned/{query}.json"),
        "uncertainty": f"results/{ds}/uncertainty.parquet",
        "uncertainty_summary": f"results/{ds}/uncertainty_summary.json",
        "reference": f"results/{ds}/sfm/reference",
    }
    review = f"{dataset_dir(ds)}/{REVIEW_FILE}"
    if Path(review).is_file():
        out["review"] = review
    if config["package"]["previous"]:
        out["previous"] = config["package"]["previous"]
    out["dcre"] = per_query(ds, "results/{ds}/evaluation/dcre/{query}.parquet")  # rule dcre_points
    return out


def previous_release(w):
    p = config["package"]["previous"]
    return {"previous": p} if p else {}


def provenance_features():
    """{rule: the feature configurations its jobs load}: the weight files the provenance hashes."""
    from refpose.baselines.conf import resolve

    r, b = config["refine"], resolve(config["baselines"], config["refine"])
    return {
        "refine_query": [r["features"], r["fallback_features"]],
        "refine_compare": [config["uncertainty"]["compare_features"]],
        "baseline_figure": [r["features"]],
        "baseline_learned_model": [b["learned_features"]],
        "baseline_query": [b["learned_features"]],  # the learned method's jobs only
    }


# The rules whose jobs a dataset needs, by kind; all_targets names their outputs from the rules
# themselves (the file names' one home is each rule's output).
DATASET_RULES = (
    "check_dataset",
    "sfm_base",
    "sfm_extend",
    "sfm_reference",
    "initial_poses",
    "mvs_depth",
    "mvs_fuse",
    "mvs_mesh",
    "refined_poses",
    "baseline_model",
    "baseline_learned_model",
    "baseline_differences",
    "uncertainty_table",
    "package",
    "package_exports",
    "package_provenance",
    "package_manifest",
)
QUERY_RULES = ("initial_pose", "refine_query", "baseline_figure", "uncertainty_query", "dcre_points")  # {query}
METHOD_RULES = ("baseline_poses",)  # {method}
QUERY_METHOD_RULES = ("baseline_query",)  # {query} and {method}
GROUND_TRUTH_RULES = ("gt_sfm", "gt_mesh", "gt_refine", "gt_floor", "gt_baselines", "gt_uncertainty", "table1_twin")
GROUND_TRUTH_QUERY_RULES = ("twin_dcre_points",)  # {query} and {ref} (TWIN_REFERENCES)
TWIN_REFERENCES = ("initial", "truth")  # the Table-1 twin's references besides the refined poses (their DCRE points)
SUBMISSION_RULES = ("evaluate",)  # where config evaluate.submissions names any
INVSFM_RULES = ("invsfm_train",)  # where refine.views names invsfm


def rule_outputs(name, **wildcards):
    """The output files of rule ``name``'s job with these wildcards."""
    return [str(p).format(**wildcards) for p in getattr(rules, name).output]


def all_targets(ds, exclude=()):
    """Every output of every job the dataset needs, the intermediate ones included: Snakemake checks only
    a target's producer for missing outputs, so a deleted intermediate that no target names (a query's
    refine/<query>.json, mesh.ply, fused.ply, sfm/base) would give "Nothing to be done"; as targets, a
    deleted one is rebuilt, and so is everything that reads it. ``exclude``: rules left out (the provenance
    job reads every output but its own and the manifest's)."""
    from refpose.baselines.conf import METHODS

    queries = query_wildcards(ds)
    t = [f for name in DATASET_RULES if name not in exclude for f in rule_outputs(name, ds=ds)]
    t += [f for name in QUERY_RULES for q in queries for f in rule_outputs(name, ds=ds, query=q)]
    t += [f for name in METHOD_RULES for m in METHODS for f in rule_outputs(name, ds=ds, method=m)]
    t += [
        f for name in QUERY_METHOD_RULES for m in METHODS for q in queries for f in rule_outputs(name, ds=ds, method=m, query=q)
    ]
    if SCALE.tiles:
        t += rule_outputs("mesh_tiles", ds=ds)
    if texture_on():
        t += rule_outputs("mesh_texture", ds=ds)
    if SCALE.group_size > 1:  # the batches' folders: each batch rule with its other wildcards
        refs = ("refined", *TWIN_REFERENCES) if has_ground_truth(ds) else ("refined",)
        per_batch = [("refine_batch", {}), ("baseline_figure_batch", {})]
        per_batch += [("baseline_batch", {"method": m}) for m in METHODS] + [("dcre_batch", {"ref": r}) for r in refs]
        per_batch += [("compare_batch", {})] if compare_features() else []
        t += [f for b in query_batches(ds) for name, wc in per_batch for f in rule_outputs(name, ds=ds, batch=b, **wc)]
    if invsfm_on():
        t += [f for name in INVSFM_RULES for f in rule_outputs(name, ds=ds)]
    if compare_features():
        t += rule_outputs("compare_poses", ds=ds)
        t += [f for q in queries for f in rule_outputs("refine_compare", ds=ds, query=q)]
    if plan(ds).from_lists:  # the day photos localized on their own
        t += sorted({loc for q in plan(ds).queries.values() if (loc := localization(ds, q))})
    if has_pairs(ds):
        t += rule_outputs("scene_difficulty", ds=ds)
    if is_synthetic(ds):
        t.append(str(rules.synthesize_scene.output.preview).format(ds=ds))
    if has_ground_truth(ds):
        t += [f for name in GROUND_TRUTH_RULES for f in rule_outputs(name, ds=ds)]
        t += [
            f
            for name in GROUND_TRUTH_QUERY_RULES
            for r in TWIN_REFERENCES
            for q in queries
            for f in rule_outputs(name, ds=ds, ref=r, query=q)
        ]
    if config["evaluate"]["submissions"]:
        t += [f for name in SUBMISSION_RULES for f in rule_outputs(name, ds=ds)]
    return t
