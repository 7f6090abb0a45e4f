"""`Stages.parallel`: independent pipeline jobs side by side in spawned processes (the demo's
and the sweep's `jobs=`)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from jepax.errors import JobFailedError, UsageError
from jepax.stages import Stages
from jepax.testing import toy_chain, toy_command, toy_job


def test_jobs_run_in_their_own_processes_and_return_in_order(tmp_path, capfd, monkeypatch):
    monkeypatch.delenv("JEPAX_DEBUG", raising=False)
    s = Stages(tmp_path)
    jobs = [(n, toy_job, (n, ["ok", str(tmp_path / f"{n}.txt")])) for n in ("a", "b", "c")]
    assert s.parallel(jobs, 2) == ["a", "b", "c"]
    pids = {(tmp_path / f"{n}.txt").read_text().split()[0] for n in "abc"}
    assert str(os.getpid()) not in pids and len(pids) == 3  # one process per job
    assert set(s.timings) == {"a", "b", "c"}  # the jobs' stage times reach the parent
    out = capfd.readouterr().out
    assert "3 jobs, 2 at a time" in out
    # Whole lines only (jobs run side by side): a start line and an end line per stage.
    for n in "abc":
        assert any(ln.endswith(f"] {n} ...") for ln in out.splitlines()), out
        assert any(f"] {n}: " in ln and ln.endswith("s") for ln in out.splitlines()), out


def test_a_jobs_stage_line_is_one_write(tmp_path, monkeypatch):
    """Jobs side by side share the terminal: each stage line, newline included, leaves in one
    write (``print`` writes the text and its newline apart, and two jobs' lines ran into one:
    "train jepax ...[demo 24s] train visual ...")."""
    monkeypatch.delenv("JEPAX_DEBUG", raising=False)

    class Recorder:
        def __init__(self):
            self.writes = []

        def write(self, text):
            self.writes.append(text)
            return len(text)

        def flush(self):
            pass

    rec = Recorder()
    monkeypatch.setattr(sys, "stdout", rec)
    s = Stages(tmp_path, "demo", whole_lines=True)
    s.run("a", None, toy_command, ["ok", str(tmp_path / "a.txt")])
    lines = [w for w in rec.writes if "] a" in w]
    assert len(lines) == 2 and all(w.endswith("\n") and w.count("\n") == 1 for w in lines)


def test_threads_are_shared_between_the_jobs(tmp_path, monkeypatch):
    import torch

    monkeypatch.setattr(torch, "get_num_threads", lambda: 4)  # the parent's share to split
    s = Stages(tmp_path)
    jobs = [(n, toy_job, (n, ["ok", str(tmp_path / f"{n}.txt")])) for n in ("a", "b")]
    s.parallel(jobs, 2)
    assert [(tmp_path / f"{n}.txt").read_text().split()[1] for n in "ab"] == ["2", "2"]


def test_a_job_left_alone_takes_the_threads_of_the_finished_ones(tmp_path, monkeypatch):
    import torch

    monkeypatch.setattr(torch, "get_num_threads", lambda: 4)
    s = Stages(tmp_path)
    short = ("short", toy_job, ("short", ["ok", str(tmp_path / "short.txt")]))
    # The long job's first stage outlasts the short job; its second starts after it ended.
    first, second = (str(tmp_path / f"long-{k}.txt") for k in range(2))
    long = ("long", toy_chain, ("long", ["sleep", first, "8"], ["ok", second]))
    s.parallel([short, long], 2)
    threads = {f: (tmp_path / f).read_text().split()[1] for f in ("short.txt", "long-0.txt")}
    assert threads == {"short.txt": "2", "long-0.txt": "2"}  # side by side: 4 // 2 each
    assert (tmp_path / "long-1.txt").read_text().split()[1] == "4"  # alone: all four


def test_one_worker_runs_the_jobs_here(tmp_path):
    s = Stages(tmp_path)
    jobs = [(n, toy_job, (n, ["ok", str(tmp_path / f"{n}.txt")])) for n in ("a", "b")]
    assert s.parallel(jobs, 1) == ["a", "b"]
    assert {(tmp_path / f"{n}.txt").read_text().split()[0] for n in "ab"} == {str(os.getpid())}
    with pytest.raises(UsageError, match="jobs must be >= 1"):
        s.parallel(jobs, 0)


def test_a_failing_job_stops_the_others_and_is_one_line(tmp_path, capfd, monkeypatch):
    monkeypatch.delenv("JEPAX_DEBUG", raising=False)
    s = Stages(tmp_path)
    jobs = [
        ("slow", toy_job, ("slow", ["sleep", str(tmp_path / "slow.txt"), "120"])),
        # fails once the sleeping job is running (a loaded machine starts processes slowly)
        ("bad", toy_job, ("bad", ["fail", "data= is missing", str(tmp_path / "slow.txt")])),
        ("never", toy_job, ("never", ["ok", str(tmp_path / "never.txt")])),
    ]
    t = time.time()
    with pytest.raises(JobFailedError, match="job bad failed: data= is missing"):
        s.parallel(jobs, 2)
    assert time.time() - t < 60  # the sleeping job was stopped, not waited for
    assert not (tmp_path / "never.txt").exists()  # nothing new starts after a failure
    pid = int((tmp_path / "slow.txt").read_text().split()[0])
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    out = capfd.readouterr().out
    assert "bad: failed after" in out and "logs/bad.log" in out  # the failing stage's log tail


def test_a_job_killed_without_a_word_is_reported(tmp_path):
    s = Stages(tmp_path)
    jobs = [(n, toy_job, (n, ["kill"])) for n in ("k1", "k2")]
    with pytest.raises(JobFailedError, match=r"job k\d died \(exit code -9\)"):
        s.parallel(jobs, 2)


_STOPPABLE = """
import sys
from pathlib import Path
from jepax import signals
from jepax.errors import JobFailedError, UsageError
from jepax.stages import Stages
from jepax.testing import toy_chain, toy_command, toy_job
signals.install()
d = Path(sys.argv[1])
jobs = [(n, toy_job, (n, ["sleep", str(d / f"{n}.txt"), "120"])) for n in ("a", "b")]
try:
    Stages(d).parallel(jobs, 2)
except signals.Interrupted as e:
    raise SystemExit(e.exit_code)
"""


def test_a_stop_signal_stops_every_job(tmp_path):
    p = subprocess.Popen([sys.executable, "-c", _STOPPABLE, str(tmp_path)])
    files = [tmp_path / "a.txt", tmp_path / "b.txt"]
    deadline = time.time() + 120
    while not all(f.exists() and f.read_text() for f in files) and time.time() < deadline:
        time.sleep(0.2)
    assert all(f.exists() for f in files), "the jobs did not start"
    p.send_signal(signal.SIGTERM)
    assert p.wait(timeout=60) == 128 + signal.SIGTERM
    for f in files:  # both job processes are gone
        with pytest.raises(ProcessLookupError):
            os.kill(int(f.read_text().split()[0]), 0)
