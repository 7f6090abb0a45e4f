"""Pipeline stages under one directory, each a command called as a function with its
overrides (a `jepax.commands.Command`): how `jepax demo` and `jepax sweep` run
(`jepax.experiment.Experiment` adds the stages they share).

    with Stages.start(out, fresh=False) as s:
        s.run("train visual", run / "meta.json", commands.train, ["arm=visual", ...])

A stage is skipped when its output exists (and is newer than what it depends on); training is
skipped when the run's meta.json says it finished its budget, and otherwise resumes from
``ckpt/last.ckpt``. So a second invocation, or one after an interruption, redoes only what is
missing.

The console gets one line per stage (its time, and for training the steps, the final
validation loss and the convergence verdict; on a terminal a live step count with an ETA);
what each stage's command prints goes to ``<out>/logs/<stage>.log`` (its tail is shown if the
stage fails). ``-v`` / ``JEPAX_DEBUG=1`` shows everything on the console instead.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import re
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from jepax import signals
from jepax.curves import check_snapshot_cooldown, check_snapshot_fractions
from jepax.dirkind import check_kind, claim_dir
from jepax.errors import JobFailedError, UsageError
from jepax.locks import DirLock


class StageCommand(Protocol):
    """What a stage runs: a `jepax.commands.Command` (or a stand-in of the same shape)."""

    def configure(self, overrides: Sequence[str]) -> Any:
        """The command's config from ``key=value`` overrides (composed and checked)."""
        ...

    def __call__(self, cfg: Any) -> Any:
        """Run the command with that config."""
        ...

    def line(self, overrides: Sequence[str]) -> str:
        """The equivalent command line (``jepax train arm=visual ...``)."""
        ...

    # Optional: ``reuse(cfg, done)`` raises when the finished output ``done`` was not made by
    # this config (another corpus, plan or scenario draw); a stage calls it before skipping.


def say(line: str, end: str = "\n") -> None:
    """Print one console line in a single write: jobs side by side share the terminal, and
    ``print`` writes the text and its newline separately, so two jobs' lines could run into
    one."""
    sys.stdout.write(line + end)
    sys.stdout.flush()


def check_snapshots(command: str, fractions: Sequence[float], cooldown: float = 0.0) -> None:
    """Refuse ``snapshots=`` that are not fractions of the budget in (0, 1), or a
    ``snapshot_cooldown=`` outside [0, 1), before any stage runs."""
    try:
        check_snapshot_fractions(fractions, "snapshots")
        check_snapshot_cooldown(cooldown, "snapshot_cooldown")
    except ValueError as e:
        raise UsageError(f"{command}: {e}") from None


class Stages:
    """The stages of one experiment directory, timed, with one console line per stage."""

    def __init__(
        self,
        out: Path,
        label: str = "demo",
        fresh: bool = False,
        t0: float | None = None,
        whole_lines: bool = False,
        thread_share: Callable[[], int] | None = None,
    ):
        self.t0 = time.time() if t0 is None else t0
        self.out = out
        self.label = label
        self.fresh = fresh
        self.whole_lines = whole_lines
        """One whole console line at a stage's start and one at its end, no live ticker: what
        a job of `parallel` prints, so that the lines of concurrent jobs do not interleave."""
        self.thread_share = thread_share
        """Torch threads for the next stage (a job of ``parallel``: its share of the cores
        among the jobs still running); None leaves the count alone."""
        self.timings: dict[str, float] = {}
        self.plan: dict | None = None
        """What the experiment records of itself in its directory's marker (`Stages.start`)."""

    def run(
        self,
        name: str,
        done: Path | None,
        command: StageCommand,
        overrides: Sequence[str],
        after: Path | None = None,
        run_dir: Path | None = None,
    ) -> Any:
        """Run ``command`` with the config of ``overrides`` unless ``done`` exists (and is newer
        than ``after``, when given); what the command returns (None when skipped).

        The config is composed and checked the way the command line does it
        (``command.configure``), and the stage's log opens with the command line that reruns
        it. ``run_dir``: the training run this stage writes (for its progress and result
        line)."""
        stamp = f"[{self.label} {time.time() - self.t0:6.0f}s]"
        if (
            done is not None
            and done.exists()
            and (after is None or done.stat().st_mtime >= after.stat().st_mtime)
        ):
            reuse = getattr(command, "reuse", None)
            if reuse is not None:  # what is reused must be what this stage would make
                reuse(command.configure(overrides), done)
            say(f"{stamp} {name}: reusing {done}")
            return None
        t = time.time()
        if self.thread_share is not None:
            import torch

            torch.set_num_threads(self.thread_share())
        line = command.line(overrides)
        if verbose():
            say(f"{stamp} {name}: {line}")
            result = command(command.configure(overrides))
        else:
            log = self.out / "logs" / f"{re.sub(r'[^A-Za-z0-9_.-]+', '-', name)}.log"
            log.parent.mkdir(parents=True, exist_ok=True)
            say(f"{stamp} {name} ...", end="\n" if self.whole_lines else "")
            live = run_dir is not None and not self.whole_lines
            ticker = None
            try:
                with _captured(log, line):
                    cfg = command.configure(overrides)
                    if live:
                        ticker = _Progress(f"{stamp} {name}", run_dir, _budget_steps(cfg))
                        ticker.start()
                    result = command(cfg)
            except BaseException as e:
                if ticker:
                    ticker.stop()
                if str(e):  # the reason, last in the log (the caller shows it in one line)
                    with log.open("a") as f:
                        f.write(f"{type(e).__name__}: {e}\n")
                lines = log.read_text(errors="replace").splitlines()
                say(
                    f"{self._end_prefix(name)} failed after {time.time() - t:.0f}s; the end "
                    f"of {log}:\n" + "\n".join("    " + ln for ln in lines[-15:])
                )
                raise
            if ticker:
                ticker.stop()
            trained = _train_result(run_dir) if run_dir else ""
            say(f"{self._end_prefix(name)} {time.time() - t:.0f}s{trained}")
        signals.check()  # never start the next stage after a stop signal
        self.timings[name] = time.time() - t
        return result

    def _end_prefix(self, name: str) -> str:
        """What precedes a stage's result: nothing on the line its start opened, or (whole
        lines) the time and the stage's name again."""
        if not self.whole_lines:
            return ""
        return f"[{self.label} {time.time() - self.t0:6.0f}s] {name}:"

    def parallel(self, jobs: Sequence[tuple[str, Callable[..., Any], tuple]], workers: int) -> list:
        """Run independent jobs ``fn(stages, *args)``, ``workers`` at a time; their results in
        the order of ``jobs``.

        ``workers=1`` runs them here, one after the other. Otherwise each job runs in its own
        (spawned) process with ``max(1, torch threads // workers)`` torch threads and a
        ``Stages`` of this directory that prints whole lines; a job's stages are the same
        commands, skipped and resumed the same way, so a stopped parallel run continues with
        any ``workers``. Why: the tiny preset's step does not use two cores fully (one process
        at 2 threads keeps ~1.3 busy), so two runs side by side at one thread each finish
        sooner than one after the other (docs/results.md, "Two runs side by side"). When fewer jobs
        than ``workers`` remain, each starts its next stage with the threads the finished
        ones left (a job's training keeps the count it started with). Only thread-count
        rounding differs from ``workers=1``.

        The first job that fails stops the others (SIGTERM: training keeps its checkpoint)
        and is raised as one line; a stop signal here stops every job the same way.
        """
        if workers < 1:
            raise UsageError(f"jepax {self.label}: jobs must be >= 1, got {workers}")
        if workers == 1 or len(jobs) <= 1:
            return [fn(self, *args) for _, fn, args in jobs]
        import multiprocessing

        import torch

        total = torch.get_num_threads()
        threads = max(1, total // workers)
        stamp = f"[{self.label} {time.time() - self.t0:6.0f}s]"
        print(
            f"{stamp} {len(jobs)} jobs, {workers} at a time, {threads} torch thread(s) each",
            flush=True,
        )
        ctx = multiprocessing.get_context("spawn")  # no fork of a process holding torch threads
        messages = ctx.Queue()
        active = ctx.Value("i", 0)  # jobs running now: each job's thread share is total // it
        results: list = [None] * len(jobs)
        pending, running = list(range(len(jobs))), {}
        try:
            while pending or running:
                while pending and len(running) < workers:
                    i = pending.pop(0)
                    name, fn, args = jobs[i]
                    spec = _JobSpec(
                        type(self), i, fn, args, self.out, self.label, self.t0, threads, total
                    )
                    running[i] = ctx.Process(
                        target=_job_main, args=(spec, messages, active), name=name
                    )
                    running[i].start()
                active.value = len(running)
                try:
                    i, kind, value, timings = messages.get(timeout=1.0)
                except queue.Empty:
                    signals.check()
                    # _job_main answers every outcome and then exits 0, so a non-zero exit
                    # code is a job gone without a word (killed, out of memory).
                    for i, p in list(running.items()):
                        if p.exitcode not in (None, 0):
                            running.pop(i)
                            raise JobFailedError(
                                f"jepax {self.label}: job {jobs[i][0]} died (exit code "
                                f"{p.exitcode}); the same command resumes it"
                            ) from None
                    continue
                running.pop(i).join()  # the next pass refills, then updates ``active``
                self.timings.update(timings)
                if kind == "ok":
                    results[i] = value
                elif kind == "stopped":
                    raise signals.Interrupted(value)
                else:
                    raise JobFailedError(f"jepax {self.label}: job {jobs[i][0]} failed: {value}")
        finally:
            for p in running.values():  # a failure or a stop: the others stop as well
                p.terminate()
            for p in running.values():
                p.join(timeout=120)
                if p.is_alive():
                    p.kill()
                    p.join()
        return results

    @classmethod
    def start(
        cls, out: str | Path, fresh: bool, label: str = "demo", plan: dict | None = None
    ) -> Stages:
        """A fresh or reused experiment directory, at most 2 torch threads (the CPU default).

        Use as ``with Stages.start(out, fresh) as s:``: the directory is locked for the block
        (a second demo or sweep on it refuses at once), and ``fresh`` empties it only once the
        lock is held, so it never deletes what another live process is writing. A directory of
        another kind (a corpus, a run), or an experiment of another ``plan`` (what the command
        records of itself: ``{"command": "demo", "suite": "tworoom"}``), is refused
        (`jepax.dirkind`).
        """
        import torch

        s = cls(Path(out), label, fresh)
        s.plan = plan
        if torch.get_num_threads() > 2:
            torch.set_num_threads(2)
        return s

    def __enter__(self) -> Stages:
        command = f"jepax {self.label}"
        check_kind(self.out, "experiment", command)  # before the lock is written into it
        self.lock = DirLock(self.out, "experiment")
        self.lock.acquire()
        try:  # fresh empties an experiment directory only, and only once the lock is held
            claim_dir(self.out, "experiment", command, self.plan, self.fresh)
        except BaseException:
            self.lock.release()
            raise
        where = "" if verbose() else f"; each stage's output in {self.out / 'logs'}/"
        print(f"jepax {self.label}: {self.out}{where}", flush=True)
        return self

    def __exit__(self, *exc) -> None:
        self.lock.release()


@dataclass
class _JobSpec:
    """What a job process of ``Stages.parallel`` needs (pickled into a spawned process)."""

    kind: type[Stages]
    """The class of the parent's stages (a subclass brings its stage helpers along)."""
    index: int
    fn: Callable[..., Any]
    args: tuple
    out: Path
    label: str
    t0: float
    threads: int
    total_threads: int


def _job_main(spec: _JobSpec, messages, active=None) -> None:
    """A job process: ``spec.fn(stages, *spec.args)``, then one message (index, kind, value,
    stage timings) with kind ``ok`` (value: the result), ``stopped`` (the signal number) or
    ``error`` (one line). ``active``: the parent's count of running jobs (a shared integer),
    from which every stage takes its share of ``spec.total_threads``."""
    import torch

    torch.set_num_threads(spec.threads)
    signals.install()

    def share() -> int:
        if active is None:
            return spec.threads
        return max(spec.threads, spec.total_threads // max(1, active.value))

    s = spec.kind(spec.out, spec.label, t0=spec.t0, whole_lines=True, thread_share=share)
    try:
        messages.put((spec.index, "ok", spec.fn(s, *spec.args), s.timings))
    except signals.Interrupted as e:
        messages.put((spec.index, "stopped", e.signum, s.timings))
    except (UsageError, JobFailedError) as e:  # a job's own code refused or failed
        messages.put((spec.index, "error", str(e), s.timings))
    except SystemExit as e:  # a stage exited (a stand-in or a plugin's command) or was stopped
        code = e.code
        if isinstance(code, int) and code > 128:
            messages.put((spec.index, "stopped", code - 128, s.timings))
        else:
            text = code if isinstance(code, str) else f"exit code {code}"
            messages.put((spec.index, "error", text, s.timings))
    except BaseException as e:
        messages.put((spec.index, "error", f"{type(e).__name__}: {e}", s.timings))


def verbose() -> bool:
    """Whether stages print everything on the console (``-v`` / ``JEPAX_DEBUG=1``) instead
    of one line each and a log."""
    return os.environ.get("JEPAX_DEBUG", "") not in ("", "0")


@contextlib.contextmanager
def _captured(log: Path, header: str):
    """Send everything a stage prints into `log`: Python's sys.stdout / sys.stderr and file
    descriptors 1 and 2 (worker processes, C libraries)."""
    sys.stdout.flush()
    sys.stderr.flush()
    with log.open("a") as f:
        f.write(f"\n$ {header}\n")
        f.flush()
        saved = []
        for fd in (1, 2):
            try:
                saved.append((fd, os.dup(fd)))
                os.dup2(f.fileno(), fd)
            except OSError:  # no such descriptor (an embedding host): Python-level only
                pass
        try:
            with contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
                yield
        finally:
            f.flush()
            for fd, copy in saved:
                os.dup2(copy, fd)
                os.close(copy)


class _Progress:
    """On a terminal, the live step count of a training stage with an ETA (from the run's
    metrics.jsonl, every few seconds), rewritten in place; nothing in a log file."""

    def __init__(self, label: str, run_dir: Path, budget: int | None) -> None:
        self.label, self.run_dir, self.budget = label, run_dir, budget
        self.console = os.fdopen(os.dup(1), "w")  # the terminal, before stage capture
        self.live = self.console.isatty()
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def start(self) -> None:
        if self.live:
            self.thread.start()

    def stop(self) -> None:
        self.done.set()
        if self.live:
            self.thread.join()
            self.console.write("\r\033[K" + self.label + " ...")
            self.console.flush()
        self.console.close()

    def _loop(self) -> None:
        t0, first = time.time(), None
        while not self.done.wait(3.0):
            step = _last_step(self.run_dir / "metrics.jsonl")
            if step is None:
                continue
            first = step if first is None else first
            text = f"step {step}" + (f"/{self.budget}" if self.budget else "")
            rate = (step - first) / max(time.time() - t0, 1e-9)
            if self.budget and rate > 0:
                text += f", ETA {(self.budget - step) / rate / 60:.1f} min"
            self.console.write(f"\r\033[K{self.label}: {text}")
            self.console.flush()


def _budget_steps(cfg: Any) -> int | None:
    """A training config's budget in optimizer steps (None: an epoch budget, or not a
    training config)."""
    try:
        steps = cfg.train.steps
    except AttributeError:
        return None
    return int(steps) if isinstance(steps, int) else None


def _last_step(metrics: Path) -> int | None:
    try:
        with metrics.open("rb") as f:
            f.seek(max(0, metrics.stat().st_size - 4096))
            lines = f.read().decode(errors="replace").splitlines()
        return int(json.loads(lines[-1])["step"]) if lines else None
    except (OSError, ValueError, KeyError, IndexError):
        return None


def _train_result(run_dir: Path) -> str:
    """`` - 912/912 steps, val loss 0.0398, loss converged`` from a run's meta.json."""
    try:
        t = json.loads((run_dir / "meta.json").read_text())["training"]
    except (OSError, ValueError, KeyError):
        return ""
    # The loss test only: the probe test needs the probes, which come after training.
    verdict = {True: "loss converged", False: "loss NOT converged", None: "no verdict"}[
        t.get("converged")
    ]
    loss = f", val loss {t['loss_end']:.4f}" if t.get("loss_end") is not None else ""
    return f" - {t['steps']}/{t['budget_steps']} steps{loss}, {verdict}"
