"""Configuration checking with messages that name the offending key (and suggest a spelling), and the
base of the dataclasses that hold the defaults of the config sections.

Each default has one home: the library's dataclasses (``refpose.sfm.conf.SfmConf``, the ``mvs`` steps'
``refpose.mvs.conf.STEP_CONFS``, ``refpose.refine.RefineConf``) and, for ``initial`` and
``datasets.*.synthetic``, the keyword defaults of the functions they configure. The schema repeats them
so that ``snakemake.utils.validate`` fills in every key (rules pass whole sections as params, whose
changes Snakemake detects); tests/test_config.py checks that the two agree, key for key. Thread counts
are no config keys: they are the jobs' ``threads`` (``--set-threads``, profiles), given to the library
as a ``threads`` argument."""

from __future__ import annotations

import dataclasses
import difflib
import math
from pathlib import Path

import yaml

from .errors import ConfigError


def load_schema(path: str | Path) -> dict:
    with open(path, encoding="utf-8") as f:
        return yaml.safe_load(f)


def _where(path) -> str:
    return ".".join(str(p) for p in path) or "(top level)"


def _subschema(schema: dict, path) -> dict:
    s = schema
    for p in path:
        if "properties" in s and p in s["properties"]:
            s = s["properties"][p]
        elif isinstance(s.get("additionalProperties"), dict):
            s = s["additionalProperties"]
        else:
            return {}
    return s


def _schema_types(schema: dict) -> set[str]:
    t = schema.get("type", [])
    types = {t} if isinstance(t, str) else set(t)
    for alt in schema.get("anyOf", []) + schema.get("oneOf", []):
        types |= _schema_types(alt)
    return types


_IS_TYPE = {
    "integer": lambda x: isinstance(x, int) and not isinstance(x, bool),
    "number": lambda x: isinstance(x, (int, float)) and not isinstance(x, bool),
    "boolean": lambda x: isinstance(x, bool),
    "null": lambda x: x is None,
    "array": lambda x: isinstance(x, list),
    "object": lambda x: isinstance(x, dict),
}


def typed_cli_values(value, schema: dict):
    """``value`` with the strings that Snakemake's ``--config`` leaves inside a mapping or a list read as
    YAML, where the schema wants a number, a boolean or null there and the string reads as one.
    ``--config 'sfm={max_num_features: 8192}'`` reaches the workflow as ``{"max_num_features": "8192"}``
    (Snakemake reads such a value with YAML's base loader, which keeps every scalar a string), which the
    schema would refuse. A top-level value (``--config reproducible=true``) is typed by Snakemake already."""
    if isinstance(value, dict):
        return {k: typed_cli_values(v, _subschema(schema, [k])) for k, v in value.items()}
    if isinstance(value, list):
        items = schema.get("items")
        return [typed_cli_values(v, items if isinstance(items, dict) else {}) for v in value]
    if not isinstance(value, str):
        return value
    types = _schema_types(schema)
    is_null = value in ("null", "~")
    if "string" in types:  # a string is valid there: only YAML's null means something else
        wanted = ["null"] if "null" in types and is_null else []
    else:
        wanted = [t for t in types if t in _IS_TYPE and (t != "null" or is_null)]
    if not wanted:
        return value
    try:
        parsed = yaml.safe_load(value)
    except yaml.YAMLError:
        return value
    return parsed if any(_IS_TYPE[t](parsed) for t in wanted) else value


def explain_errors(config: dict, schema: dict) -> list[str]:
    """Human-readable problems of ``config`` against ``schema`` (empty when valid)."""
    import jsonschema

    validator = jsonschema.Draft202012Validator(schema)
    msgs = []
    for err in sorted(validator.iter_errors(config), key=lambda e: list(map(str, e.absolute_path))):
        path = list(err.absolute_path)
        if err.validator == "additionalProperties":
            known = sorted(_subschema(schema, path).get("properties", {}))
            extra = sorted(set(err.instance) - set(known)) if isinstance(err.instance, dict) else []
            msgs += [unknown_key(key, known, _where(path)) for key in extra]
        elif err.validator == "required":
            msgs.append(f"{_where(path)}: {err.message}")
        else:
            msgs.append(f"{_where(path)}: {err.message}")
    return msgs


def check_config(config: dict, schema_path: str | Path) -> None:
    """Raise ConfigError listing every problem; also checks that ``dataset`` names a known dataset."""
    schema = load_schema(schema_path)
    msgs = explain_errors(config, schema) + non_finite(config)
    if not msgs:
        ds = config["dataset"]
        if ds not in config["datasets"]:
            hint = difflib.get_close_matches(ds, list(config["datasets"]), n=1)
            msgs.append(
                f"dataset '{ds}' is not one of datasets: {', '.join(config['datasets'])}"
                + (f" (did you mean '{hint[0]}'?)" if hint else "")
            )
    if msgs:
        raise ConfigError("invalid configuration:\n  - " + "\n  - ".join(msgs))


def non_finite(value, path=()) -> list[str]:
    """A problem for every NaN or infinite number in ``value`` (YAML's .nan and .inf pass JSON Schema's
    bounds, since every comparison with NaN is false)."""
    if isinstance(value, dict):
        return [m for k, v in value.items() for m in non_finite(v, path + (k,))]
    if isinstance(value, (list, tuple)):
        return [m for i, v in enumerate(value) for m in non_finite(v, path + (i,))]
    if isinstance(value, float) and not math.isfinite(value):
        return [f"{_where(path)}: {value} is not a finite number"]
    return []


class Section:
    """Base of the frozen dataclasses that hold a config section's defaults: their fields are the keys."""

    @classmethod
    def keys(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls)]

    @classmethod
    def from_conf(cls, conf: dict | None = None):
        """From a config section (a dict as in config.yaml; a missing key takes the field's default).
        A key that is no field is an error: the schema and the fields must name the same keys."""
        conf = conf or {}
        known = cls.keys()
        unknown = [k for k in conf if k not in known]
        if unknown:
            raise ConfigError(f"{cls.__name__}: " + "; ".join(unknown_key(k, known) for k in unknown))
        # YAML has lists where the (hashable, frozen) dataclasses hold tuples
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in conf.items()})


def unknown_key(key: str, known: list[str], where: str | None = None) -> str:
    """What is wrong with ``key``, with the nearest known spelling (or the known keys)."""
    hint = difflib.get_close_matches(key, known, n=1)
    sug = f" (did you mean '{hint[0]}'?)" if hint else (f"; known keys: {', '.join(known)}" if known else "")
    return f"unknown key '{key}'" + (f" in {where}" if where else "") + sug
