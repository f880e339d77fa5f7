"""refpose's log messages: in a rule's log file in the one format, once, and in a library user's own
logging configuration otherwise."""

import logging
import os
import re
from types import SimpleNamespace

import pytest

from refpose.errors import ConfigError
from refpose.log import tag
from refpose.smk import rule_log

LINE = r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d (?P<level>[A-Z]+) \[(?P<tag>[^\]]+)\] (?P<message>.*)"


def test_rule_log_writes_refpose_messages_to_the_log_file_once(tmp_path, caplog):
    caplog.set_level(logging.INFO)  # a handler on the root logger, as an application's own configuration has
    log = tmp_path / "logs" / "rule.log"
    with rule_log(SimpleNamespace(log=[str(log)], rule="r")):
        logging.getLogger("refpose.x").info("iteration 1: 12 matches")
        logging.getLogger("refpose.mvs.pipeline").warning("photometric 1/3")
        logging.getLogger("refpose.x").debug("not at INFO")
        print("a print", flush=True)
        os.write(1, b"a C++ library's line\n")
    logging.getLogger("refpose.x").info("after the rule")
    lines = log.read_text().splitlines()
    assert lines[2:] == ["a print", "a C++ library's line"]
    parsed = [re.fullmatch(LINE, x) for x in lines[:2]]
    assert all(parsed), lines
    assert [m.group("level", "tag", "message") for m in parsed] == [
        ("INFO", "x", "iteration 1: 12 matches"),
        ("WARNING", "mvs", "photometric 1/3"),
    ]
    # the root handler did not see them during the rule, and sees refpose's messages again afterwards
    assert [r.getMessage() for r in caplog.records] == ["after the rule"]
    assert not logging.getLogger("refpose").handlers and logging.getLogger("refpose").propagate


def test_rule_log_logs_a_refpose_error_and_exits_1(tmp_path, capsys):
    log = tmp_path / "rule.log"
    with pytest.raises(SystemExit) as e:
        with rule_log(SimpleNamespace(log=[str(log)], rule="r")):
            raise ConfigError("refine.select: 'first' is not one of best, last")
    assert e.value.code == 1
    (line,) = log.read_text().splitlines()
    m = re.fullmatch(LINE, line)
    assert m and m.group("level", "tag", "message") == ("ERROR", "refpose", "refine.select: 'first' is not one of best, last")
    assert "ERROR in rule r: refine.select" in capsys.readouterr().err


def test_the_tag_is_the_stage_below_refpose():
    assert [tag(n) for n in ("refpose.refine.loop", "refpose.refine", "refpose.mvs.pipeline", "refpose", "other.mod")] == [
        "refine",
        "refine",
        "mvs",
        "refpose",
        "other.mod",
    ]


def test_importing_refpose_configures_no_logging():
    import refpose.refine  # noqa: F401
    import refpose.smk  # noqa: F401

    assert not logging.getLogger("refpose").handlers and logging.getLogger("refpose").level == logging.NOTSET
