"""Helpers for the thin scripts that Snakemake rules call: logging to the rule's log file and
turning refpose's own errors into one clear line instead of a traceback."""

from __future__ import annotations

import contextlib
import os
import sys
import traceback
from pathlib import Path

from .errors import RefposeError


@contextlib.contextmanager
def rule_log(snakemake):
    """Send stdout/stderr — Python's and that of C++ libraries such as COLMAP's — to the rule's log;
    on a RefposeError print its message (log and console) and exit 1."""
    log = Path(snakemake.log[0]) if len(snakemake.log) else None
    if log is None:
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

    def restore():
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
        print(f"ERROR: {e}", flush=True)
        restore()
        print(f"ERROR in rule {snakemake.rule}: {e} (log: {log})", file=sys.stderr)
        sys.exit(1)
    except BaseException:
        traceback.print_exc()
        restore()
        raise
    else:
        restore()
