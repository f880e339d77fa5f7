"""Helpers for the thin scripts that Snakemake rules call: logging to the rule's log file and
turning refpose's own errors into one clear line instead of a traceback."""

from __future__ import annotations

import contextlib
import os
import sys
import traceback
from pathlib import Path

from .errors import RefposeError
from .log import logging_to


@contextlib.contextmanager
def rule_log(snakemake):
    """Send stdout/stderr — Python's and that of C++ libraries such as COLMAP's — and refpose's log
    messages (INFO and above, in refpose.log's format, once) to the rule's log; on a RefposeError log
    its message and print it on the console, and exit 1."""
    log = Path(snakemake.log[0]) if len(snakemake.log) else None
    if log is None:  # refpose's messages go to the job's stderr then
        with logging_to(sys.stderr):
            yield
        return
    log.parent.mkdir(parents=True, exist_ok=True)
    f = open(log, "w", buffering=1, encoding="utf-8")
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    old = sys.stdout, sys.stderr
    os.dup2(f.fileno(), 1)
    os.dup2(f.fileno(), 2)
    sys.stdout = sys.stderr = f
    logs = contextlib.ExitStack()
    logger = logs.enter_context(logging_to(f))

    def restore():
        logs.close()
        f.flush()
        sys.stdout, sys.stderr = old
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])
        f.close()

    try:
        yield
    except RefposeError as e:
        logger.error(e)
        restore()
        print(f"ERROR in rule {snakemake.rule}: {e} (log: {log})", file=sys.stderr)
        sys.exit(1)
    except BaseException:
        traceback.print_exc()
        restore()
        raise
    else:
        restore()


def read_input(snakemake, key: str, reader, default=None):
    """``reader`` of the job's input ``key`` where its rule declares one (an optional file), else ``default``."""
    return reader(snakemake.input[key]) if key in snakemake.input.keys() else default


def known_cameras(snakemake) -> dict:
    """{name: pycolmap.Camera} a job's rule hands it: the db_intrinsics.txt file where it is an input (a
    synthetic dataset), else the images' own lines of it as ``params.cameras`` (rules/common.smk)."""
    from . import io

    return read_input(snakemake, "db_intrinsics", io.read_cameras) or io.cameras_from_records(
        snakemake.params.cameras, "db_intrinsics.txt"
    )
