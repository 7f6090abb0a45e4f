"""The stages every experiment directory is made of: one arm's training run and its probes, its
closed-loop control, the random and expert reference rows, and the report. Each is a
`jepax.commands` function run by `jepax.stages.Stages` (skipped when done, resumed when
interrupted, one console line and one log); `jepax demo` and `jepax sweep` are sequences of
them.

    with Experiment.start(out, fresh=False) as s:
        run = s.train_and_probe("jepax", corpus, "tiny", seed=0)
        s.control("jepax", run, corpus, "tiny", ["planner=cem"])
        s.report([str(run)], s.references(corpus, "tiny"), corpus)
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path

from jepax import commands
from jepax.curves import control_path
from jepax.stages import Stages, verbose


def run_finished(run: Path) -> bool:
    """Whether ``run/meta.json`` records a finished training budget."""
    meta = run / "meta.json"
    try:
        return bool(json.loads(meta.read_text()).get("training", {}).get("finished"))
    except (OSError, ValueError):
        return False


def kept_snapshots(run: Path) -> list[tuple[Path, Path, str]]:
    """(snapshot folder, its eval folder, stage label ``<run>@<step>``) of each snapshot the
    run kept (``<run>/snapshots/step-<N>/weights.pt``)."""
    out = []
    for snap in sorted((run / "snapshots").glob("step-*")):
        if (snap / "weights.pt").is_file():
            label = f"{run.name}@{snap.name.split('-', 1)[1].lstrip('0') or '0'}"
            out.append((snap, run / "eval" / "snapshots" / snap.name, label))
    return out


class Experiment(Stages):
    """`Stages` with the stages the demo and the sweep share."""

    def train_and_probe(
        self,
        arm: str,
        corpus: Path,
        preset: str,
        seed: int,
        name: str | None = None,
        train_overrides: list[str] = (),
        snapshots: Sequence[float] = (),
        snapshot_cooldown: float = 0.0,
    ) -> Path:
        """`jepax train`, `probe latents`, `probe forecast` and `probe decode` for one arm, and
        the same probes of each snapshot the run kept (``eval/snapshots/step-<N>/``: the probe
        test of convergence, ``jepax.curves.probe_settling``).

        Args:
            arm: the arm to train.
            corpus: the corpus directory.
            preset: size preset of every stage.
            seed: the training seed.
            name: run directory name under ``<out>/runs`` (default: the arm).
            train_overrides: extra ``jepax train`` overrides (``train.steps=912``, ...).
            snapshots: ``train.snapshots`` of the run (fractions of the budget; a run resumed
                or reused without them is probed at its end only).
            snapshot_cooldown: ``train.snapshot_cooldown`` (each snapshot annealed over this
                fraction of the budget: the model of a shorter budget).
        """
        run = self.out / "runs" / (name or arm)
        overrides = [
            f"arm={arm}",
            f"data={corpus}",
            f"preset={preset}",
            f"out={run}",
            f"seed={seed}",
            "train.progress=false",
            *([f"train.snapshots=[{','.join(map(str, snapshots))}]"] if snapshots else []),
            *(
                [f"train.snapshot_cooldown={snapshot_cooldown}"]
                if snapshots and snapshot_cooldown
                else []
            ),
            *train_overrides,
        ]
        self.run(
            f"train {run.name}",
            run / "meta.json" if run_finished(run) else None,
            commands.train,
            overrides,
            run_dir=run,
        )
        self._probe(run, run / "eval", run.name, corpus, preset)
        for snap, ev, label in kept_snapshots(run):
            self._probe(snap, ev, label, corpus, preset)
        return run

    def _probe(self, model: Path, ev: Path, label: str, corpus: Path, preset: str) -> None:
        """Latents of ``model`` (a run or a snapshot folder) and its forecast and decode probes
        into ``ev``, each skipped when newer than what it reads."""
        weights = model / "deploy" / "weights.pt" if (model / "deploy").is_dir() else None
        self.run(
            f"latents {label}",
            ev / "latents.npz",
            commands.probe,
            ["kind=latents", f"run={model}", f"data={corpus}", f"out={ev / 'latents.npz'}"],
            after=weights or model / "weights.pt",
        )
        for kind in ("forecast", "decode"):  # the protocol follows the corpus (probe.protocol=auto)
            self.run(
                f"{kind} {label}",
                ev / f"{kind}.json",
                commands.probe,
                [
                    f"kind={kind}",
                    f"latents={ev / 'latents.npz'}",
                    f"preset={preset}",
                    f"out={ev}",
                    "progress=false",
                ],
                after=ev / "latents.npz",
            )

    def control(
        self,
        arm: str,
        run: Path,
        corpus: Path,
        preset: str,
        planner: list[str],
        name: str = "control",
        extra: Sequence[str] = (),
        snapshots: bool = False,
    ):
        """`jepax control` of a trained run (two videos) into ``eval/control.json``, or with
        another ``name`` into ``eval/<name>/control.json`` (a second draw: ``extra`` control
        overrides, e.g. ``scenarios.unsolved_only=true``); skipped when newer than the deployed
        weights. With ``snapshots``, each snapshot the run kept is evaluated the same way, on
        the same scenarios, into ``eval/snapshots/step-<N>/`` (no videos; the control test of
        convergence, ``jepax.curves.control_settling``)."""
        models = [(run, run / "deploy" / "weights.pt", run / "eval", run.name, 2)]
        if snapshots:
            models += [(m, m / "weights.pt", ev, label, 0) for m, ev, label in kept_snapshots(run)]
        for model, weights, ev, label, videos in models:
            out = control_path(ev, name).parent
            self.run(
                f"{name} {label}",
                out / "control.json",
                commands.control,
                [
                    f"run={model}",
                    f"data={corpus}",
                    *planner,
                    f"preset={preset}",
                    f"out={out}",
                    f"videos={videos}",
                    *extra,
                ],
                after=weights,
            )

    def references(
        self, corpus: Path, preset: str, name: str = "refs", extra: Sequence[str] = ()
    ) -> list[str]:
        """Random and expert control rows on the same scenarios (``<out>/<name>/{random,
        expert}``; ``extra``: the control overrides of the draw they accompany)."""
        refs = []
        for ref in ("random", "expert"):
            d = self.out / name / ref
            refs.append(str(d))
            self.run(
                f"control {ref}" if name == "refs" else f"control {ref} ({name})",
                d / "control.json",
                commands.control,
                [f"data={corpus}", f"planner={ref}", f"preset={preset}", f"out={d}", *extra],
            )
        return refs

    def report(
        self,
        runs: list[str],
        refs: list[str],
        corpus: Path,
        name: str = "report",
        note: str | None = None,
        control_result: str = "control",
    ) -> Path:
        """`jepax report` over ``runs`` and ``refs`` into ``<out>/<name>`` (with ``note``, a
        markdown text, under its title; ``control_result``: which control result of each run,
        `ReportConfig.control_result`); prints it."""
        report = self.out / name
        overrides = [f"runs=[{','.join(runs)}]", f"refs=[{','.join(refs)}]", f"out={report}"]
        if control_result != "control":
            overrides.append(f"control_result={control_result}")
        if note:
            path = self.out / f"{name}_note.md"
            path.write_text(note)
            overrides.append(f"note={path}")
        self.run("report", None, commands.report, overrides)
        total = time.time() - self.t0
        print(
            f"[{self.label} {total:6.0f}s] done. Stage times (s): "
            + ", ".join(f"{k} {v:.0f}" for k, v in self.timings.items())
        )
        md = (report / "report.md").read_text()
        print(md if verbose() else headline(md))
        print(f"report: {report / 'report.md'}\ncorpus: {corpus}\nruns: {self.out / 'runs'}")
        return report / "report.md"


def headline(md: str) -> str:
    """The title, scale note and the paper-layout tables (``(Table N layout)`` sections and the
    convergence table) of a report.md: what the console shows at the end."""
    keep, out = False, []
    for line in md.splitlines():
        if line.startswith("## "):
            keep = "layout)" in line or "convergence" in line
        elif line.startswith("# ") or line.startswith("**Scale.**"):
            out += [line, ""]
            continue
        if keep and not line.startswith("!["):
            out.append(line)
    return "\n".join(out).strip() + "\n"
