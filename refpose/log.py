"""refpose's progress messages: every module logs to a child of the ``refpose`` logger
(``logging.getLogger(__name__)``), and one format writes them, tagged with the stage the module belongs
to (``refpose.refine.loop`` -> ``[refine]``, ``refpose.mvs.pipeline`` -> ``[mvs]``), as the progress
lines of a Snakemake log read.

Importing refpose configures nothing: a library user sees INFO progress once they configure logging
(``logging.basicConfig(level=logging.INFO)``, or ``with refpose.log.logging_to(sys.stderr):`` for this
format); without any configuration Python still prints warnings and errors on stderr. The rules'
scripts get the format on their log file from ``refpose.smk.rule_log``."""

from __future__ import annotations

import contextlib
import logging

FORMAT = "%(asctime)s %(levelname)s [%(tag)s] %(message)s"
DATEFMT = "%Y-%m-%d %H:%M:%S"


def tag(name: str) -> str:
    """The stage of logger ``name``: its first part below ``refpose`` (``refpose`` itself, and loggers
    outside refpose, keep their name)."""
    parts = name.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "refpose" else name


class Formatter(logging.Formatter):
    """FORMAT, with the record's stage tag."""

    def __init__(self):
        super().__init__(FORMAT, DATEFMT)

    def format(self, record: logging.LogRecord) -> str:
        record.tag = tag(record.name)
        return super().format(record)


@contextlib.contextmanager
def logging_to(stream, level: int = logging.INFO):
    """Write refpose's messages of ``level`` and above to ``stream`` in FORMAT while the block runs. They
    do not propagate further meanwhile, so a handler the caller has on the root logger does not print
    them a second time; level and propagation are restored afterwards."""
    logger = logging.getLogger("refpose")
    handler = logging.StreamHandler(stream)
    handler.setFormatter(Formatter())
    saved = logger.level, logger.propagate
    logger.addHandler(handler)
    logger.setLevel(level)
    logger.propagate = False
    try:
        yield logger
    finally:
        logger.removeHandler(handler)
        handler.close()
        logger.setLevel(saved[0])
        logger.propagate = saved[1]
