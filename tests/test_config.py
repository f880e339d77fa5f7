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
