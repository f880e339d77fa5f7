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


# --- stale locks ---------------------------------------------------------------------------------
# A Snakemake run killed with kill -9 leaves .snakemake/locks/ behind, and the next run stops with
# "Directory cannot be locked". `make demo` calls `python -m refpose.smk unlock-stale` first.

LOCKS = Path(".snakemake") / "locks"


def processes():
    """(pid, argv, cwd) of every process whose command line can be read; cwd None where it cannot be read
    (another user's process)."""
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        try:
            cwd = os.readlink(d / "cwd")
        except OSError:
            cwd = None
        yield int(d.name), [a.decode("utf-8", "replace") for a in argv if a], cwd


def is_snakemake(argv) -> bool:
    """Whether a command line runs Snakemake: its entry point, or a Python running that entry point or
    ``-m snakemake`` (not a command that merely names it as an argument, e.g. ``sh -c '… snakemake'``)."""
    if not argv:
        return False
    if Path(argv[0]).name == "snakemake":
        return True
    if not Path(argv[0]).name.startswith("python"):
        return False
    args = list(argv[1:])
    while args and args[0].startswith("-") and args[0] != "-m":  # the interpreter's own options
        args.pop(0)
    if args[:1] == ["-m"]:
        return len(args) > 1 and args[1].split(".")[0] == "snakemake"
    return bool(args) and Path(args[0]).name == "snakemake"


def _ancestors() -> set[int]:
    """This process and its parents (make's shell, ``timeout``, ...): none of them holds a lock."""
    out, pid = set(), os.getpid()
    while pid > 1 and pid not in out:
        out.add(pid)
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
            pid = int(stat.rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            break
    return out


def live_snakemake(workdir, procs=None) -> list[int]:
    """Pids of the Snakemake processes (and script jobs) that may hold ``workdir``'s lock: those running
    in it, and those whose folder cannot be read (they might)."""
    workdir = os.path.realpath(workdir)
    mine = _ancestors()
    return [
        pid
        for pid, argv, cwd in (processes() if procs is None else procs)
        if pid not in mine and _of_a_run(argv) and (cwd is None or os.path.realpath(cwd) == workdir)
    ]


def _of_a_run(argv) -> bool:
    """Snakemake itself, or one of its script jobs (``python …/.snakemake/scripts/tmp….py``), which may
    outlive a killed Snakemake and still write outputs."""
    return is_snakemake(argv) or any(f"{os.sep}.snakemake{os.sep}scripts{os.sep}" in a for a in argv[1:2])


def unlock_stale(workdir=".", snakemake="snakemake", procs=None, run=None, say=print) -> str:
    """Unlock ``workdir`` (``snakemake --unlock``) when it holds a lock and no Snakemake process runs in
    it: the lock of a killed run. Never when a live run may hold it: then raise RefposeError naming its
    pids. Returns what was found: 'none' (no lock), 'unlocked'."""
    import subprocess

    locks = Path(workdir) / LOCKS
    if not locks.is_dir() or not any(locks.iterdir()):
        return "none"
    live = live_snakemake(workdir, procs)
    if live:
        raise RefposeError(
            f"{locks} is held by a running Snakemake (pid {', '.join(map(str, live))}) in this folder: "
            "wait for it to finish, or stop it; the lock is left alone"
        )
    say(f"[demo] stale lock in {locks}/ (no Snakemake process runs in this folder: a killed run?); snakemake --unlock")
    (run or subprocess.run)([snakemake, "--unlock", "--cores", "1"], cwd=workdir, check=True)
    return "unlocked"


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m refpose.smk", description="workflow helpers")
    sub = ap.add_subparsers(dest="cmd", required=True)
    u = sub.add_parser("unlock-stale", help="unlock the lock a killed Snakemake run left behind (never a live run's)")
    u.add_argument("--snakemake", default="snakemake", help="the snakemake executable")
    u.add_argument("--workdir", default=".")
    args = ap.parse_args(argv)
    try:
        unlock_stale(args.workdir, args.snakemake)
    except RefposeError as e:
        print(f"[demo] {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
