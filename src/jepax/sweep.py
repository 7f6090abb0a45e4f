"""`jepax sweep`: a comparison of arms as one experiment on one fixed corpus.

    jepax sweep data=data/tworoom arms=[visual,jepax,regress,shuffle] seeds=[0,1,2] \\
        preset=tiny out=runs/sweep-tworoom                      # 12 runs, probes, control, report
    jepax sweep data=data/tworoom arms=[visual,jepax] steps=[228,456,912,1824] with_control=false \\
        out=runs/budget-tworoom                                 # the training-budget sweep

Every (arm, seed[, budget]) is trained with the same preset, budget and optimisation
(``train_overrides=[...]`` adds overrides for all of them), then probed (latents, forecast,
decode; also the model of half the budget, the run at 40 % annealed over 10 % more steps,
``snapshots=[0.4] snapshot_cooldown=0.1``, for the probe test of convergence) and, with
``with_control=true``, evaluated in closed loop on the same scenarios (the snapshot too, for
the control test of convergence, ``snapshot_control=true``) with the corpus's suite's planner
(``Suite.control_defaults``: z-CEM with one action prior on the tabletop suite, CEM with LeWM's
protocol on a single-task env), beside random and expert reference rows. Each stage is skipped
when done and training resumes from its checkpoint, so an interrupted sweep continues where it
stopped when run again. The report (``<out>/report``) aggregates seeds (mean ± SD, seed dots),
runs the paired tests (episode-clustered sign-flip over the scenarios pooled across seeds,
exact McNemar per seed), shows each run's loss curve and convergence verdict, and, with several
budgets, drift and R² against the budget.

Layout::

    <out>/sweep.json                        the plan (corpus, arms, seeds, budgets, overrides)
    <out>/runs/<arm>_seed<s>[_steps<n>]/    a `jepax train` run with eval/ (probes, control)
    <out>/action_prior/                     z-CEM's action VAE (a suite whose planner needs it)
    <out>/refs/{random,expert}/             reference control rows
    <out>/report/                           `jepax report` over every run
    <out>/{refs,report}-unsolved/           the unsolved-only draw beside it (``unsolved_too``)
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import DictConfig

from jepax import commands
from jepax.conf import DEFAULT_PRESET
from jepax.data.corpus import read_manifest, write_json_atomic
from jepax.envs.suites import Suite, suite_of
from jepax.errors import UsageError
from jepax.experiment import Experiment
from jepax.pipelines import default_out
from jepax.stages import check_snapshots, say

UNSOLVED = "scenarios.unsolved_only=true"
"""The control override of the unsolved-only draw (``SweepConfig.unsolved_too``)."""
UNSOLVED_RESULT = "control-unsolved"
"""Its control result in every run's ``eval/`` (the report's ``control_result``)."""


@dataclass
class SweepConfig:
    """`jepax sweep data=<corpus> arms=[...] seeds=[...] [steps=[...]] preset=<p> out=<dir>`."""

    data: str | None = None
    """The corpus every run trains and is evaluated on (made by `jepax collect`)."""
    arms: list[str] = field(default_factory=lambda: ["visual", "jepax"])
    """Arms to compare (jepax.objectives.ARMS)."""
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    """Training seeds; the corpus, its splits and the control scenarios stay fixed."""
    steps: list[int] | None = None
    """Training budgets in optimizer steps (``train.steps``); null: the preset's budget."""
    train_overrides: list[str] = field(default_factory=list)
    """Extra `jepax train` overrides applied to every run, quoted for Hydra:
    ``"train_overrides=['train.optim.lr=5e-4','model.vision.patch_size=16']"``."""
    preset: str = DEFAULT_PRESET
    """smoke | tiny | paper, for every stage."""
    out: str | None = None
    """Sweep directory (default runs/sweep-<time>)."""
    with_control: bool = True
    """Also evaluate every run in closed loop (and the random / expert references)."""
    unsolved_too: bool = False
    """Beside that draw, LeWM's protocol restricted to starts that do not already meet their
    goal (``scenarios.unsolved_only=true``; for corpora such as Cube's, where most goals 25 env
    steps ahead are met at the start): every run's ``eval/control-unsolved/``, the references
    in ``refs-unsolved/`` and a second report, ``report-unsolved/``. Single-task suites only."""
    snapshots: list[float] = field(default_factory=lambda: [0.4])
    """``train.snapshots`` of every run: the deployed model kept at these fractions of the
    budget is probed like the final one (the probe test of convergence, ``jepax.curves``);
    [] skips it."""
    snapshot_cooldown: float = 0.1
    """``train.snapshot_cooldown`` of every run: each snapshot annealed to zero over this
    fraction of the budget ([0.4] with 0.1: the model of half the budget); 0: raw snapshots."""
    snapshot_control: bool = True
    """Also evaluate each snapshot in closed loop, on the same scenarios and draws as its final
    model (``eval/snapshots/step-<N>/control.json``): the control test of convergence
    (``jepax.curves.control_settling``; one more control per run and draw)."""
    jobs: int = 1
    """Runs trained and evaluated side by side, each in its own process with an equal share of
    the torch threads (``Experiment.parallel``); 2 on a 2-core CPU finishes tiny sweeps sooner."""
    fresh: bool = False
    """Delete `out` first instead of resuming."""


def run_name(arm: str, seed: int, steps: int | None) -> str:
    """The run directory name of one (arm, seed, budget) under ``<out>/runs``."""
    return f"{arm}_seed{seed}" + (f"_steps{steps}" if steps is not None else "")


def _check_plan(c: SweepConfig, out: Path) -> None:
    """Refuse a sweep directory made for another corpus or preset; record the plan (arms,
    seeds and budgets may grow between invocations: finished runs are reused)."""
    from jepax.objectives import ARMS

    unknown = [a for a in c.arms if a not in ARMS]
    if unknown:
        raise UsageError(f"jepax sweep: unknown arms {unknown}; arms: {', '.join(ARMS)}")
    if not c.seeds or any(s < 0 for s in c.seeds):
        raise UsageError(f"jepax sweep: seeds must be a non-empty list of ints >= 0, got {c.seeds}")
    if c.steps is not None and (not c.steps or any(n < 1 for n in c.steps)):
        raise UsageError(f"jepax sweep: steps must be a list of ints >= 1, got {c.steps}")
    check_snapshots("jepax sweep", c.snapshots, c.snapshot_cooldown)
    if c.unsolved_too and not c.with_control:
        raise UsageError("jepax sweep: unsolved_too=true needs with_control=true")
    plan = {
        "data": str(Path(c.data).resolve()),
        "preset": c.preset,
        "train_overrides": list(c.train_overrides),
        "arms": list(c.arms),
        "seeds": list(c.seeds),
        "steps": c.steps,
    }
    path = out / "sweep.json"
    if path.is_file():
        old = json.loads(path.read_text())
        for key in ("data", "preset", "train_overrides"):
            if old.get(key) != plan[key]:
                raise UsageError(
                    f"jepax sweep: {out} is a sweep with {key}={old.get(key)!r}, not "
                    f"{plan[key]!r}; use another out= or fresh=true"
                )
    write_json_atomic(path, plan)


@commands.command("sweep", "sweep", (), lambda: SweepConfig)
def sweep(cfg: DictConfig) -> Path:
    """`jepax sweep`: ``run_sweep`` of the composed config; its report.md."""
    c = commands.structured(SweepConfig, cfg)
    c.out = c.out or default_out("sweep")
    print(f"jepax sweep: arms={c.arms} seeds={c.seeds} steps={c.steps} data={c.data} -> {c.out}")
    return run_sweep(c)


def run_sweep(c: SweepConfig) -> Path:
    """Train, probe, evaluate and report every (arm, seed, budget); returns report.md."""
    if not c.data:
        raise UsageError("jepax sweep needs data=<corpus dir> (made by `jepax collect`)")
    manifest = read_manifest(Path(c.data))
    corpus = Path(c.data).resolve()
    suite = suite_of(manifest)
    if c.unsolved_too and suite.pipeline != "single_task":
        raise UsageError(
            f"jepax sweep: unsolved_too=true needs a single-task corpus (LeWM's protocol); "
            f"{c.data} is a {suite.name} corpus"
        )
    with Experiment.start(c.out, c.fresh, label="sweep", plan={"command": "sweep"}) as s:
        _check_plan(c, s.out)
        return _sweep(c, s, suite, corpus)


def _sweep(c: SweepConfig, s: Experiment, suite: Suite, corpus: Path) -> Path:
    defaults = suite.control_defaults
    planner = [f"planner={defaults.planner}"]
    p = f"preset={c.preset}"
    if c.with_control and defaults.action_prior:
        prior = s.out / "action_prior"
        s.run(
            "action prior",
            prior / "action_prior" / "weights.pt",
            commands.train_action_prior,
            [f"data={corpus}", p, f"out={prior}", "seed=0"],
        )
        planner.append(f"planner.prior={prior / 'action_prior'}")
    budgets = c.steps or [None]
    plan = [(a, seed, n) for n in budgets for seed in c.seeds for a in c.arms]
    jobs = []
    for i, (arm, seed, steps) in enumerate(plan, 1):
        name = run_name(arm, seed, steps)
        extra = [*c.train_overrides, *([f"train.steps={steps}"] if steps is not None else [])]
        args = (f"run {i}/{len(plan)}", arm, seed, name, corpus, extra, c, planner)
        jobs.append((name, _sweep_run, args))
    runs = [str(run) for run in s.parallel(jobs, c.jobs)]
    refs = s.references(corpus, c.preset) if c.with_control else []
    if c.unsolved_too:
        unsolved = s.references(corpus, c.preset, "refs-unsolved", [UNSOLVED])
        s.report(runs, unsolved, corpus, "report-unsolved", control_result=UNSOLVED_RESULT)
    return s.report(runs, refs, corpus)


def _sweep_run(
    s: Experiment,
    counter: str,
    arm: str,
    seed: int,
    name: str,
    corpus: Path,
    extra: list[str],
    c: SweepConfig,
    planner: list[str],
) -> Path:
    """One (arm, seed, budget) of a sweep: train, probe, control (a job of
    ``Experiment.parallel``)."""
    say(f"[sweep] {counter}: {name}")
    run = s.train_and_probe(
        arm,
        corpus,
        c.preset,
        seed,
        name=name,
        train_overrides=extra,
        snapshots=c.snapshots,
        snapshot_cooldown=c.snapshot_cooldown,
    )
    snaps = c.snapshot_control
    if c.with_control:
        s.control(arm, run, corpus, c.preset, planner, snapshots=snaps)
    if c.unsolved_too:
        s.control(arm, run, corpus, c.preset, planner, UNSOLVED_RESULT, [UNSOLVED], snaps)
    return run
