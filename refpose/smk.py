"""Helpers for the thin scripts that Snakemake rules call: logging to the rule's log file and
turning refpose's own errors into one clear line instead of a traceback."""

from __future__ import annotations

import contextlib
import sys
import traceback
from pathlib import Path

from .errors import RefposeError


@contextlib.contextmanager
def rule_log(snakemake):
    """Send stdout/stderr to the rule's log (if any); on a RefposeError print its message and exit 1."""
    log = Path(snakemake.log[0]) if len(snakemake.log) else None
    f = None
    if log:
        log.parent.mkdir(parents=True, exist_ok=True)
        f = open(log, "w", buffering=1, encoding="utf-8")
        old = sys.stdout, sys.stderr
        sys.stdout = sys.stderr = f
    try:
        yield
    except RefposeError as e:
        print(f"ERROR: {e}", flush=True)
        if f:
            sys.stdout, sys.stderr = old
            f.close()
            print(f"ERROR in rule {snakemake.rule}: {e}", file=sys.stderr)
        sys.exit(1)
    except Exception:
        traceback.print_exc()
        raise
    finally:
        if f and not f.closed:
            sys.stdout, sys.stderr = old
            f.close()
