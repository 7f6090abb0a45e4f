"""`jepax demo`: the whole pipeline at one preset, each stage a real `jepax` command.

    jepax demo                          # preset=tiny, out=runs/demo (the CPU default)
    jepax demo preset=smoke out=/tmp/d  # a minute or two: what CI runs
    jepax demo fresh=true               # start clean instead of reusing finished stages
    jepax demo suite=tworoom            # LeWM's Two-Room: visual, jepax, shuffle (Tables 1-2)

Stages (each skipped when its output already exists, so a second run reuses everything):

    <out>/corpus                        jepax collect preset=<p>
    <out>/action_prior                  jepax train-action-prior
    <out>/runs/<arm>                    jepax train arm=<arm>          for each arm
    <out>/runs/<arm>/eval/latents.npz   jepax probe latents
    <out>/runs/<arm>/eval/{forecast,decode}.json   jepax probe forecast | decode
    <out>/runs/<arm>/eval/imagine.*     jepax probe imagine            (visual, jepax)
    <out>/runs/<arm>/eval/control.json  jepax control planner=zcem
    <out>/refs/{random,expert}          jepax control planner=random | expert
    <out>/report                        jepax report
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from jepax.cli import main as jepax
from jepax.data.corpus import read_manifest


class _Stages:
    """The demo's stages under one directory: each a real `jepax` command, skipped when its
    output exists (and is newer than what it depends on), timed."""

    def __init__(self, out: Path):
        self.t0 = time.time()
        self.out = out
        self.timings: dict[str, float] = {}

    def run(self, name: str, done: Path | None, argv: list[str], after: Path | None = None):
        """Run `jepax <argv>` unless `done` exists (and is newer than `after`, when given)."""
        stamp = f"[demo {time.time() - self.t0:6.0f}s]"
        if (
            done is not None
            and done.exists()
            and (after is None or done.stat().st_mtime >= after.stat().st_mtime)
        ):
            print(f"{stamp} {name}: reusing {done}")
            return
        print(f"{stamp} {name}: jepax {' '.join(argv)}", flush=True)
        t = time.time()
        jepax(argv)
        self.timings[name] = time.time() - t

    @staticmethod
    def start(out: str | Path, fresh: bool) -> _Stages:
        """A fresh or reused demo directory, at most 2 torch threads (the CPU default)."""
        import torch

        out = Path(out)
        if fresh and out.exists():
            shutil.rmtree(out)
        out.mkdir(parents=True, exist_ok=True)
        if torch.get_num_threads() > 2:
            torch.set_num_threads(2)
        return _Stages(out)

    def train_and_probe(self, arm: str, corpus: Path, preset: str, seed: int) -> Path:
        """`jepax train`, `probe latents`, `probe forecast` and `probe decode` for one arm."""
        run = self.out / "runs" / arm
        ev = run / "eval"
        p = f"preset={preset}"
        # Always called: training resumes from ckpt/last.ckpt and returns at once when done.
        self.run(
            f"train {arm}",
            None,
            [
                "train",
                f"arm={arm}",
                f"data={corpus}",
                p,
                f"out={run}",
                f"seed={seed}",
                "train.progress=false",
            ],
        )
        self.run(
            f"latents {arm}",
            ev / "latents.npz",
            ["probe", "latents", f"run={run}", f"data={corpus}", f"out={ev / 'latents.npz'}"],
            after=run / "deploy" / "weights.pt",
        )
        for kind in ("forecast", "decode"):  # the protocol follows the corpus (probe.protocol=auto)
            self.run(
                f"{kind} {arm}",
                ev / f"{kind}.json",
                ["probe", kind, f"latents={ev / 'latents.npz'}", p, f"out={ev}", "progress=false"],
                after=ev / "latents.npz",
            )
        return run

    def control(self, arm: str, run: Path, corpus: Path, preset: str, planner: list[str]):
        self.run(
            f"control {arm}",
            run / "eval" / "control.json",
            [
                "control",
                f"run={run}",
                f"data={corpus}",
                *planner,
                f"preset={preset}",
                f"out={run / 'eval'}",
                "videos=2",
            ],
            after=run / "deploy" / "weights.pt",
        )

    def references(self, corpus: Path, preset: str) -> list[str]:
        """Random and expert control rows on the same scenarios."""
        refs = []
        for ref in ("random", "expert"):
            d = self.out / "refs" / ref
            refs.append(str(d))
            self.run(
                f"control {ref}",
                d / "control.json",
                ["control", f"data={corpus}", f"planner={ref}", f"preset={preset}", f"out={d}"],
            )
        return refs

    def report(self, runs: list[str], refs: list[str], corpus: Path) -> Path:
        report = self.out / "report"
        self.run(
            "report",
            None,
            ["report", f"runs=[{','.join(runs)}]", f"refs=[{','.join(refs)}]", f"out={report}"],
        )
        total = time.time() - self.t0
        print(
            f"[demo {total:6.0f}s] done. Stage times (s): "
            + ", ".join(f"{k} {v:.0f}" for k, v in self.timings.items())
        )
        print(f"report: {report / 'report.md'}\ncorpus: {corpus}\nruns: {self.out / 'runs'}")
        print((report / "report.md").read_text())
        return report / "report.md"


LEWM_ARMS = ["visual", "jepax", "shuffle"]
"""Arms of `jepax demo suite=<env>` unless `arms=` is given."""


def run_lewm_demo(suite: str, preset: str, out: str, arms: list[str], fresh: bool, seed: int):
    """`jepax demo suite=<pusht|tworoom|cube|reacher>`: collect -> train each arm -> latents,
    forecast (single-task residual protocol), decode -> control with LeWM's protocol (CEM) and
    the random / expert references -> report (Tables 1-2 layout)."""
    s = _Stages.start(out, fresh)
    corpus = s.out / "corpus"
    s.run(
        "collect",
        corpus / "manifest.json",
        ["collect", f"suite={suite}", f"preset={preset}", f"out={corpus}", f"seed={seed}"],
    )
    runs = []
    for arm in arms:
        run = s.train_and_probe(arm, corpus, preset, seed)
        s.control(arm, run, corpus, preset, ["planner=cem"])
        runs.append(str(run))
    return s.report(runs, s.references(corpus, preset), corpus)


def run_demo(preset: str, out: str, arms: list[str], fresh: bool, seed: int) -> Path:
    s = _Stages.start(out, fresh)
    corpus, prior = s.out / "corpus", s.out / "action_prior"
    p = f"preset={preset}"
    s.run("collect", corpus / "manifest.json", ["collect", p, f"out={corpus}", f"seed={seed}"])
    s.run(
        "action prior",
        prior / "action_prior" / "weights.pt",
        ["train-action-prior", f"data={corpus}", p, f"out={prior}", f"seed={seed}"],
    )
    # Figure 9 uses a stacking episode (the paper's eraser-on-block when the corpus has it).
    configs = read_manifest(corpus)["configs"]
    stacks = [c for c in configs if c.startswith("stack-")]
    imagine_cfg = (
        "stack-eraser-on-block"
        if "stack-eraser-on-block" in stacks
        else (stacks[0] if stacks else configs[0])
    )
    runs = []
    for arm in arms:
        run = s.train_and_probe(arm, corpus, preset, seed)
        ev = run / "eval"
        if arm in ("visual", "jepax"):  # Figure 9: imagined rollouts of a stacking episode
            s.run(
                f"imagine {arm}",
                ev / "imagine.json",
                [
                    "probe",
                    "imagine",
                    f"run={run}",
                    f"data={corpus}",
                    p,
                    f"out={ev}",
                    f"imagine.configs=[{imagine_cfg}]",
                    "imagine.episodes=2",
                    "progress=false",
                ],
                after=run / "deploy" / "weights.pt",
            )
        s.control(
            arm, run, corpus, preset, ["planner=zcem", f"planner.prior={prior / 'action_prior'}"]
        )
        runs.append(str(run))
    return s.report(runs, s.references(corpus, preset), corpus)
