"""The workflow on a real SLURM cluster: a one-node cluster on localhost (scripts/slurm-test-cluster.sh),
the tiny dataset in a cheap configuration through SfM, MVS and refinement with ``--executor slurm
--profile profiles/slurm``, compared with a local run of the same configuration. Skipped, with the
script's reason, where the cluster cannot start (not root, no slurm-wlm/munge packages and no apt-get).
Also: the profiles and the resource estimates (refpose/resources.py) without a cluster."""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from refpose.resources import DEFAULT, Scale, estimate

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "slurm-test-cluster.sh"
DS = "tinyslurm"
# cheap: small stereo views without propagation, a coarse mesh, two refinement iterations, one feature
# configuration (the benchmarked jobs: 44 s of CPU time in all, measured on 2 shared cores), one job per query
CHEAP = f"""dataset: {DS}
datasets: {{{DS}: {{}}}}
mvs: {{max_image_size: 192, coarse_planes: 48, propagation: false, poisson_depth: 8}}
refine: {{num_iterations: 2, fallback_features: null, group_size: 1}}
uncertainty: {{compare_features: null, draws: 5}}
reproducible: true
"""
TARGET = f"results/{DS}/refined_poses.txt"
# the jobs of that target, one SLURM job each
JOBS = {"sfm_base": 1, "sfm_extend": 1, "initial_pose": 3, "mvs_depth": 1, "mvs_fuse": 1, "mvs_mesh": 1, "mesh_texture": 1}
JOBS |= {"refine_query": 3, "refined_poses": 1}


def _checkout(dst: Path, dataset: Path) -> Path:
    from test_workflow import copy_checkout

    copy_checkout(dst)
    shutil.copytree(dataset, dst / "data" / DS, ignore=shutil.ignore_patterns("ground_truth", "scene.json", "preview.jpg"))
    (dst / "cheap.yaml").write_text(CHEAP)
    return dst


def _snakemake_cmd(*args):
    return [sys.executable, "-m", "snakemake", "--configfile", "cheap.yaml", *args, TARGET]


def _env():
    # the jobs SLURM starts run `python -m snakemake` of this environment: its bin first on PATH
    return dict(os.environ, PYOPENGL_PLATFORM="egl", PATH=f"{Path(sys.executable).parent}:{os.environ['PATH']}")


@pytest.fixture(scope="module")
def slurm_run(tmp_path_factory, tiny_dataset):
    """The cheap tiny workflow under SLURM; squeue's view of every job at the end (squeue.txt)."""
    root = _checkout(tmp_path_factory.mktemp("slurm") / "refpose", tiny_dataset)
    cmd = " ".join(
        [
            *map(str, _snakemake_cmd("--profile", "profiles/slurm", "--slurm-init-seconds-before-status-checks", "1")),
            "&& squeue --states=all --noheader --format='%i|%T|%j' >squeue.txt",
        ]
    )
    r = subprocess.run(
        ["bash", str(SCRIPT), str(root.parent / "cluster"), "--", "bash", "-c", cmd],
        cwd=root,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=1800,
    )
    if r.returncode == 77:
        pytest.skip("no SLURM test cluster here: " + (r.stderr.strip().splitlines() or ["(no reason given)"])[-1])
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
    return root


@pytest.fixture(scope="module")
def local_run(tmp_path_factory, tiny_dataset, slurm_run):
    root = _checkout(tmp_path_factory.mktemp("local") / "refpose", tiny_dataset)
    r = subprocess.run(_snakemake_cmd("--cores", "2"), cwd=root, env=_env(), capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
    return root


def test_every_job_ran_under_slurm(slurm_run):
    """Each job has SLURM's own log, named by its SLURM job id, and squeue reports every one COMPLETED."""
    logs = sorted((slurm_run / "logs" / "slurm").rglob("*.log"))
    by_rule = {}
    for p in logs:
        rule = p.relative_to(slurm_run / "logs" / "slurm").parts[0].removeprefix("rule_")
        by_rule.setdefault(rule, []).append(int(p.stem))  # <jobid>.log
        assert "Finished jobid" in p.read_text(), p  # the job step's snakemake ran the rule
    assert {r: len(ids) for r, ids in by_rule.items()} == JOBS
    ids = [i for v in by_rule.values() for i in v]
    states = dict(line.split("|")[:2] for line in (slurm_run / "squeue.txt").read_text().split())
    assert {int(i) for i in states} >= set(ids)
    assert all(states[str(i)] == "COMPLETED" for i in ids), states


def test_slurm_outputs_equal_the_local_run(slurm_run, local_run):
    """The same files with the same contents, apart from time fields (tests/test_resume.py's comparison):
    both runs are reproducible (``reproducible: true``), so where a job runs does not change what it writes."""
    from test_resume import differences

    assert differences(local_run / "results" / DS, slurm_run / "results" / DS, ("the local run", "the SLURM run")) == []
    assert (slurm_run / "results" / DS / "mesh" / "mesh.ply").stat().st_size > 100_000


# --- without a cluster -------------------------------------------------------------------------------


def _profile(name):
    return yaml.safe_load((REPO / "profiles" / name / "config.yaml").read_text())


def test_profiles_parse_and_agree():
    slurm, gpu, local = _profile("slurm"), _profile("slurm-gpu"), _profile("local")
    assert slurm["executor"] == gpu["executor"] == "slurm" and "executor" not in local
    assert slurm["default-resources"] == DEFAULT  # the rules without a measured estimate
    assert slurm["slurm-status-command"] == "squeue"  # no accounting storage needed (README)
    assert slurm["config"] == ["sensitivity={cells_per_job: 1}"]  # the grid spread over the cluster
    # the GPU profile is the CPU one plus the GPU request of the depth maps
    assert {k: v for k, v in gpu.items() if k != "set-resources"} == slurm
    assert gpu["set-resources"] == {"mvs_depth": {"gpu": 1}}


def test_estimates_scale_as_measured():
    """Hand computations from the measured figures in refpose/resources.py (x1.5 memory, x3 time)."""
    # mvs_depth, 119 views at 512 px: (650 + 0.6 * 119) * 1.5 = 1082 -> 1100 MB; 6.2 * 119 * 3 / 60 = 36.9 -> 37 min
    assert estimate("mvs_depth", Scale(views=119)) == {"mem_mb": 1100, "runtime": 37}
    # at 1024 px: 4x the pixels: (2600 + 71.4) * 1.5 = 4007 -> 4100 MB; 147.6 min -> 148
    assert estimate("mvs_depth", Scale(views=119, image_size=1024)) == {"mem_mb": 4100, "runtime": 148}
    # mvs_mesh one Poisson level lower: 400 + 750 -> 1725 -> 1800 MB; 90 s * 3 = 4.5 min -> at least 10
    assert estimate("mvs_mesh", Scale(poisson_depth=10)) == {"mem_mb": 1800, "runtime": 10}
    # refine_query, 2 M faces, a 4000 x 3000 query (6.25x the pixels), 5 iterations, with a fallback:
    # (900 + 800 + 5000) * 1.5 = 10050 -> 10100 MB; (10 + 9.5 * 5 * 2 * 6.25) * 3 / 60 = 30.2 -> 31 min
    big = Scale(query_pixels=4000 * 3000, feature_configs=2)
    assert estimate("refine_query", big) == {"mem_mb": 10100, "runtime": 31}
    # a retry asks for twice as much; a rule without a measurement gets the default
    assert estimate("refine_query", big, attempt=2) == {"mem_mb": 20200, "runtime": 62}
    assert estimate("package") == DEFAULT


def test_dry_run_shows_the_estimates(tmp_path, tiny_dataset):
    root = _checkout(tmp_path / "refpose", tiny_dataset)
    r = subprocess.run(_snakemake_cmd("-n", "--cores", "2"), cwd=root, env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    res = dict(re.findall(r"^rule (\w+):\n(?:    .*\n)*?    resources: (.*)$", r.stdout, flags=re.M))
    # mvs_depth of the tiny dataset: 28 listed model images at 192 px: (650 * 0.1406 + 0.6 * 28) * 1.5 = 162 -> 200 MB
    assert "mem_mb=200," in res["mvs_depth"] and "runtime=10" in res["mvs_depth"], res["mvs_depth"]


def test_the_cluster_script_skips_without_slurm(tmp_path):
    """No SLURM commands on PATH and no apt-get allowed: exit 77 (pytest's skip), saying what is missing."""
    bin_ = tmp_path / "bin"
    bin_.mkdir()
    for tool in ("mkdir", "id"):
        (bin_ / tool).symlink_to(shutil.which(tool))
    r = subprocess.run(
        [shutil.which("bash"), str(SCRIPT), str(tmp_path / "cluster"), "--", "true"],
        env={"PATH": str(bin_), "REFPOSE_SKIP_APT": "1"},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 77, r.stderr
    assert "SKIP" in r.stderr and "slurm-wlm" in r.stderr, r.stderr
