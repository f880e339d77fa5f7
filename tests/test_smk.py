"""`make demo` after a kill -9: a stale Snakemake lock is found, said and unlocked; a live run's never."""

import os

import pytest

from refpose.errors import RefposeError
from refpose.smk import is_snakemake, live_snakemake, unlock_stale


@pytest.fixture
def locked(tmp_path):
    locks = tmp_path / ".snakemake" / "locks"
    locks.mkdir(parents=True)
    (locks / "0.input.lock").write_text("data/x/db_images.txt\n")
    return tmp_path


def _runner(calls):
    def run(cmd, cwd, check):
        calls.append((cmd, cwd))
        for f in (cwd / ".snakemake" / "locks").iterdir():
            f.unlink()

    return run


def test_command_lines_that_run_snakemake():
    assert is_snakemake(["/repo/.venv/bin/python", ".venv/bin/snakemake", "--cores", "2"])
    assert is_snakemake(["snakemake", "-n"])
    assert is_snakemake(["python3", "-m", "snakemake", "--cores", "1"])
    assert not is_snakemake(["python", "-m", "refpose.smk", "unlock-stale"])
    assert is_snakemake(["/work/main/.venv/bin/python", "-u", ".venv/bin/snakemake", "--cores", "2"])
    assert not is_snakemake(["vim", "rules/snakemake_notes.txt"])
    # commands that only name it (make's shell, timeout, this helper) are no Snakemake
    assert not is_snakemake(["/bin/sh", "-c", ".venv/bin/python -m refpose.smk unlock-stale --snakemake .venv/bin/snakemake"])
    assert not is_snakemake(["timeout", "300", ".venv/bin/python", "-m", "refpose.smk", "--snakemake", ".venv/bin/snakemake"])
    assert not is_snakemake(["python", "-m", "refpose.smk", "unlock-stale", "--snakemake", ".venv/bin/snakemake"])


def test_stale_lock_is_unlocked(locked, tmp_path):
    calls, said = [], []
    other = tmp_path / "elsewhere"
    other.mkdir()
    procs = [
        (101, ["python", ".venv/bin/snakemake", "--cores", "2"], str(other)),  # a run in another folder
        (102, ["bash"], str(locked)),  # something else in this folder
    ]
    out = unlock_stale(locked, "snake", procs=procs, run=_runner(calls), say=said.append)
    assert out == "unlocked" and calls == [(["snake", "--unlock", "--cores", "1"], locked)]
    assert "stale lock" in said[0] and "no Snakemake process runs in this folder" in said[0]
    assert not any((locked / ".snakemake" / "locks").iterdir())
    assert unlock_stale(locked, procs=procs, run=_runner(calls), say=said.append) == "none" and len(calls) == 1


def test_live_run_s_lock_is_never_touched(locked):
    calls = []
    procs = [(201, ["/usr/bin/python3", "/repo/.venv/bin/snakemake", "--cores", "2"], str(locked))]
    with pytest.raises(RefposeError, match=r"held by a running Snakemake \(pid 201\) in this folder"):
        unlock_stale(locked, procs=procs, run=_runner(calls))
    # a Snakemake whose folder cannot be read might be the owner: left alone too
    with pytest.raises(RefposeError, match=r"pid 202"):
        unlock_stale(locked, procs=[(202, ["snakemake"], None)], run=_runner(calls))
    # a script job that outlived its killed Snakemake still writes outputs
    job = ["/repo/.venv/bin/python", f"{locked}/.snakemake/scripts/tmpab12.refine_query.py"]
    with pytest.raises(RefposeError, match=r"pid 203"):
        unlock_stale(locked, procs=[(203, job, str(locked))], run=_runner(calls))
    assert calls == [] and any((locked / ".snakemake" / "locks").iterdir())


def test_no_lock_nothing_to_do(tmp_path):
    assert unlock_stale(tmp_path, procs=[], run=lambda *a, **k: pytest.fail("ran")) == "none"


def test_live_snakemake_reads_this_machine_s_processes(tmp_path):
    # the real process list: this test's own process is no Snakemake and is left out
    assert os.getpid() not in live_snakemake(tmp_path)
