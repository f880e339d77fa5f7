"""Configuration validation: a wrong or misspelled key is a clear error naming the key."""

import copy
from pathlib import Path

import pytest
import yaml

from refpose.config import check_config
from refpose.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
SCHEMA = REPO / "schemas" / "config.schema.yaml"


@pytest.fixture
def config():
    return yaml.safe_load((REPO / "config.yaml").read_text())


def test_shipped_config_is_valid(config):
    check_config(config, SCHEMA)


def test_misspelled_key_is_named_with_suggestion(config):
    bad = copy.deepcopy(config)
    bad["datasets"]["synthtown"]["synthetic"]["sede"] = 3
    with pytest.raises(ConfigError) as e:
        check_config(bad, SCHEMA)
    msg = str(e.value)
    assert "unknown key 'sede' in datasets.synthtown.synthetic (did you mean 'seed'?)" in msg


def test_unknown_top_level_key(config):
    bad = dict(config, datset="x")
    with pytest.raises(ConfigError, match="unknown key 'datset' in \\(top level\\) \\(did you mean 'dataset'\\?\\)"):
        check_config(bad, SCHEMA)


def test_wrong_type_and_enum(config):
    bad = copy.deepcopy(config)
    bad["datasets"]["synthtown"]["synthetic"]["seed"] = "zero"
    bad["datasets"]["synthtown"]["synthetic"]["preset"] = "huge"
    with pytest.raises(ConfigError) as e:
        check_config(bad, SCHEMA)
    assert "datasets.synthtown.synthetic.seed: 'zero' is not of type 'integer'" in str(e.value)
    assert "datasets.synthtown.synthetic.preset: 'huge' is not one of ['default', 'tiny']" in str(e.value)


def test_unknown_dataset(config):
    with pytest.raises(ConfigError, match="dataset 'synthtwn' is not one of datasets: .* \\(did you mean 'synthtown'\\?\\)"):
        check_config(dict(config, dataset="synthtwn"), SCHEMA)


# Each default has one home, the library's: the dataclasses of the sections, and for ``initial`` and
# ``datasets.*.synthetic`` the keyword defaults of the functions they configure. The schema repeats them
# so that validation fills in every key; these tests keep the two in step.
def _homes():
    from refpose.baselines import BaselineConf
    from refpose.dataset import check_image_links
    from refpose.evaluate.conf import EvaluateConf
    from refpose.initial import InitialConf
    from refpose.invsfm import InvsfmConf
    from refpose.mvs.conf import STEP_CONFS
    from refpose.package import PackageConf
    from refpose.refine import RefineConf
    from refpose.scale import ScaleConf
    from refpose.sensitivity import SensitivityConf
    from refpose.sfm.conf import SfmConf
    from refpose.synthetic.scene import synthesize
    from refpose.uncertainty import UncertaintyConf

    mvs = list(dict.fromkeys(c for confs in STEP_CONFS.values() for c in confs))
    return {
        ("sfm",): [SfmConf],
        ("mvs",): mvs,
        ("refine",): [RefineConf, ScaleConf],
        ("initial",): [InitialConf],
        ("invsfm",): [InvsfmConf],
        ("baselines",): [BaselineConf],
        ("uncertainty",): [UncertaintyConf],
        ("sensitivity",): [SensitivityConf],
        ("evaluate",): [EvaluateConf],
        ("package",): [PackageConf],
        ("datasets", "*"): [check_image_links],
        ("datasets", "*", "synthetic"): [synthesize],
    }


# RefineConf.num_threads is set from the job's threads (scripts/refine_query.py), not from the config; so is
# synthesize's threads (scripts/synthesize_scene.py)
RUNTIME = {("refine",): {"num_threads"}, ("datasets", "*", "synthetic"): {"threads"}}


def _library_defaults(homes) -> dict:
    """{key: default} of a section's homes (dataclass fields, or keyword parameters with a default)."""
    import dataclasses
    import inspect

    out = {}
    for h in homes:
        if dataclasses.is_dataclass(h):
            kv = {f.name: f.default_factory() if f.default is dataclasses.MISSING else f.default for f in dataclasses.fields(h)}
        else:
            kv = {n: p.default for n, p in inspect.signature(h).parameters.items() if p.default is not p.empty}
        assert not set(kv) & set(out), f"{h.__name__} repeats keys of the section's other dataclasses: {set(kv) & set(out)}"
        out.update(kv)
    return out


def _sections(schema: dict, path=()):
    """(path, properties) of every object in the schema that has its own properties (``*``: any name)."""
    if "properties" in schema and path:
        yield path, schema["properties"]
    for name, sub in schema.get("properties", {}).items():
        yield from _sections(sub, path + (name,))
    if isinstance(schema.get("additionalProperties"), dict):
        yield from _sections(schema["additionalProperties"], path + ("*",))


def _plain(v):
    """A default as YAML writes it: lists for tuples; bools apart from the numbers they equal."""
    v = list(v) if isinstance(v, tuple) else v
    return (type(v) is bool, v)


def test_schema_defaults_agree_with_the_dataclasses():
    import jsonschema

    from refpose.config import load_schema

    schema = load_schema(SCHEMA)
    homes = _homes()
    sections = dict(_sections(schema))
    assert set(homes) == {p for p, props in sections.items() if any("default" in s for s in props.values())}
    for path, home in homes.items():
        props = {k: s for k, s in sections[path].items() if "properties" not in s}  # a nested section has its own homes
        lib = {k: v for k, v in _library_defaults(home).items() if k not in RUNTIME.get(path, ())}
        where = ".".join(path)
        assert sorted(set(props) - set(lib)) == [], f"{where}: schema keys without a home in {[h.__name__ for h in home]}"
        assert sorted(set(lib) - set(props)) == [], f"{where}: library settings the schema does not know"
        for key, s in props.items():
            if "default" not in s:  # only where "not given" means nothing to do (synthesize's overrides=None)
                assert lib[key] is None, f"{where}.{key}: the schema has no default but the library has {lib[key]!r}"
                continue
            assert _plain(s["default"]) == _plain(lib[key]), f"{where}.{key}: schema {s['default']!r}, library {lib[key]!r}"
            jsonschema.validate(s["default"], s)


def test_thread_counts_are_no_config_keys():
    """Threads are the jobs' resources (--set-threads, profiles), given to the code as ``threads``."""
    from refpose.config import load_schema

    for path, props in _sections(load_schema(SCHEMA)):
        assert not {k for k in props if "thread" in k}, ".".join(path)


def test_section_dataclasses_reject_unknown_keys():
    from refpose.mvs.pipeline import step_confs
    from refpose.sfm.conf import SfmConf

    assert SfmConf.from_conf({"max_num_features": 512}).max_num_features == 512
    with pytest.raises(ConfigError, match="SfmConf: unknown key 'num_threads'"):
        SfmConf.from_conf({"max_num_features": 512, "num_threads": 2})
    # a step takes its own keys from the whole section, and rejects a key of no step
    (mesh,) = step_confs("mesh", {"poisson_depth": 8, "voxel": 0.05})
    assert mesh.poisson_depth == 8
    stereo = step_confs("depth", {"propagation_offsets": [2, 8]})[2]
    assert stereo.propagation_offsets == (2, 8)  # YAML lists become the dataclass's tuples
    with pytest.raises(ConfigError, match="mvs: unknown key 'ncc_epsilon' \\(did you mean 'ncc_eps'\\?\\)"):
        step_confs("fuse", {"ncc_epsilon": 1e-6})


def test_mvs_step_keys_split_the_section():
    """rules/common.smk passes each MVS rule its step's keys: together the section, none in two steps
    but the backend (depth maps and their fusion follow it), so that a meshing change keeps the depth maps."""
    from refpose.config import load_schema
    from refpose.mvs.conf import STEP_CONFS, step_keys

    keys = {s: set(step_keys(s)) for s in STEP_CONFS}
    assert set().union(*keys.values()) == set(load_schema(SCHEMA)["properties"]["mvs"]["properties"])
    assert keys["depth"] & keys["fuse"] == {"backend"} and not keys["mesh"] & (keys["depth"] | keys["fuse"])
    assert {"poisson_depth", "trim_distance"} <= keys["mesh"] and {"ncc_eps", "propagation_passes"} <= keys["depth"]


def test_nan_and_infinite_numbers_are_named(config):
    """YAML's .nan passes every JSON Schema bound (comparisons with NaN are false): refused by name."""
    config = dict(config)
    config["refine"] = {"ransac_max_error_px": float("nan")}
    config["mvs"] = {"voxel": float("inf")}
    with pytest.raises(ConfigError) as e:
        check_config(config, SCHEMA)
    assert "refine.ransac_max_error_px: nan is not a finite number" in str(e.value)
    assert "mvs.voxel: inf is not a finite number" in str(e.value)


def test_nested_command_line_values_are_typed_by_the_schema(config):
    """Snakemake's own parser of --config keeps every scalar inside a mapping a string; the workflow reads
    them as YAML where the schema wants a number, a boolean or null, and leaves the rest as they are."""
    from snakemake.cli import parse_config

    from refpose.config import check_config, load_schema, typed_cli_values

    schema = load_schema(SCHEMA)
    cli = parse_config(
        [
            "sfm={max_num_features: 8192, refine_intrinsics: true}",
            "refine={features: xfeat, tile_far_m: null, views: [mesh], min_effective_inliers: 12}",
            "baselines={learned_features: null}",
        ]
    )
    assert cli["sfm"]["max_num_features"] == "8192"  # what Snakemake gives
    typed = typed_cli_values(cli, schema)
    assert typed["sfm"] == {"max_num_features": 8192, "refine_intrinsics": True}
    assert typed["refine"] == {"features": "xfeat", "tile_far_m": None, "views": ["mesh"], "min_effective_inliers": 12}
    assert typed["baselines"] == {"learned_features": None}
    merged = {**config, **{k: {**config.get(k, {}), **v} for k, v in typed.items()}}
    check_config(merged, SCHEMA)
    # a value that is no number stays a string, and the check names it
    bad = typed_cli_values(parse_config(["sfm={max_num_features: lots}"]), schema)
    with pytest.raises(ConfigError, match=r"sfm\.max_num_features: 'lots' is not of type 'integer'"):
        check_config({**config, "sfm": {**config["sfm"], **bad["sfm"]}}, SCHEMA)
