"""Configuration checking with messages that name the offending key (and suggest a spelling)."""

from __future__ import annotations

import difflib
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


def explain_errors(config: dict, schema: dict) -> list[str]:
    """Human-readable problems of ``config`` against ``schema`` (empty when valid)."""
    import jsonschema

    validator = jsonschema.Draft7Validator(schema)
    msgs = []
    for err in sorted(validator.iter_errors(config), key=lambda e: list(map(str, e.absolute_path))):
        path = list(err.absolute_path)
        if err.validator == "additionalProperties":
            known = sorted(_subschema(schema, path).get("properties", {}))
            extra = sorted(set(err.instance) - set(known)) if isinstance(err.instance, dict) else []
            for key in extra:
                hint = difflib.get_close_matches(key, known, n=1)
                sug = f" (did you mean '{hint[0]}'?)" if hint else (f"; known keys: {', '.join(known)}" if known else "")
                msgs.append(f"unknown key '{key}' in {_where(path)}{sug}")
        elif err.validator == "required":
            msgs.append(f"{_where(path)}: {err.message}")
        else:
            msgs.append(f"{_where(path)}: {err.message}")
    return msgs


def check_config(config: dict, schema_path: str | Path) -> None:
    """Raise ConfigError listing every problem; also checks that ``dataset`` names a known dataset."""
    schema = load_schema(schema_path)
    msgs = explain_errors(config, schema)
    if not msgs:
        ds = config["dataset"]
        if ds not in config["datasets"]:
            hint = difflib.get_close_matches(ds, list(config["datasets"]), n=1)
            msgs.append(f"dataset '{ds}' is not one of datasets: {', '.join(config['datasets'])}"
                        + (f" (did you mean '{hint[0]}'?)" if hint else ""))
    if msgs:
        raise ConfigError("invalid configuration:\n  - " + "\n  - ".join(msgs))
