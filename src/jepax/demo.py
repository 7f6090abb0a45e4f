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


LEWM_ARMS = ["visual", "jepax", "shuffle"]
"""Arms of `jepax demo suite=<env>` unless `arms=` is given."""


def run_lewm_demo(suite: str, preset: str, out: str, arms: list[str], fresh: bool, seed: int):
    """`jepax demo suite=<pusht|tworoom|cube|reacher>`: collect -> train each arm -> latents,
    forecast (single-task residual protocol), decode -> control with LeWM's protocol (CEM) and
    the random / expert references -> report (Tables 1-2 layout)."""
    import torch

    out = Path(out)
    if fresh and out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    if torch.get_num_threads() > 2:
        torch.set_num_threads(2)
    s = _Stages(out)
    corpus = out / "corpus"
    p = f"preset={preset}"
    s.run(
        "collect",
        corpus / "manifest.json",
        ["collect", f"suite={suite}", p, f"out={corpus}", f"seed={seed}"],
    )
    runs = []
    for arm in arms:
        run = out / "runs" / arm
        ev = run / "eval"
        runs.append(str(run))
        s.run(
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
        weights = run / "deploy" / "weights.pt"
        s.run(
            f"latents {arm}",
            ev / "latents.npz",
            ["probe", "latents", f"run={run}", f"data={corpus}", f"out={ev / 'latents.npz'}"],
            after=weights,
        )
        for kind in ("forecast", "decode"):
            s.run(
                f"{kind} {arm}",
                ev / f"{kind}.json",
                [
                    "probe",
                    kind,
                    f"latents={ev / 'latents.npz'}",
                    p,
                    f"out={ev}",
                    "probe.protocol=singletask",
                    "progress=false",
                ],
                after=ev / "latents.npz",
            )
        s.run(
            f"control {arm}",
            ev / "control.json",
            ["control", f"run={run}", f"data={corpus}", "planner=cem", p, f"out={ev}", "videos=2"],
            after=weights,
        )
    refs = []
    for ref in ("random", "expert"):
        d = out / "refs" / ref
        refs.append(str(d))
        s.run(
            f"control {ref}",
            d / "control.json",
            ["control", f"data={corpus}", f"planner={ref}", p, f"out={d}"],
        )
    report = out / "report"
    s.run(
        "report",
        None,
        ["report", f"runs=[{','.join(runs)}]", f"refs=[{','.join(refs)}]", f"out={report}"],
    )
    total = time.time() - s.t0
    print(
        f"[demo {total:6.0f}s] done. Stage times (s): "
        + ", ".join(f"{k} {v:.0f}" for k, v in s.timings.items())
    )
    print(f"report: {report / 'report.md'}\ncorpus: {corpus}\nruns: {out / 'runs'}")
    print((report / "report.md").read_text())
    return report / "report.md"


def run_demo(preset: str, out: str, arms: list[str], fresh: bool, seed: int) -> Path:
    import torch

    out = Path(out)
    if fresh and out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    if torch.get_num_threads() > 2:
        torch.set_num_threads(2)
    s = _Stages(out)
    corpus, prior = out / "corpus", out / "action_prior"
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
        run = out / "runs" / arm
        ev = run / "eval"
        runs.append(str(run))
        # Always called: training resumes from ckpt/last.ckpt and returns at once when done.
        s.run(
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
        weights = run / "deploy" / "weights.pt"
        s.run(
            f"latents {arm}",
            ev / "latents.npz",
            ["probe", "latents", f"run={run}", f"data={corpus}", f"out={ev / 'latents.npz'}"],
            after=weights,
        )
        for kind in ("forecast", "decode"):
            s.run(
                f"{kind} {arm}",
                ev / f"{kind}.json",
                ["probe", kind, f"latents={ev / 'latents.npz'}", p, f"out={ev}", "progress=false"],
                after=ev / "latents.npz",
            )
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
                after=weights,
            )
        s.run(
            f"control {arm}",
            ev / "control.json",
            [
                "control",
                f"run={run}",
                f"data={corpus}",
                "planner=zcem",
                f"planner.prior={prior / 'action_prior'}",
                p,
                f"out={ev}",
                "videos=2",
            ],
            after=weights,
        )
    refs = []
    for ref in ("random", "expert"):
        d = out / "refs" / ref
        refs.append(str(d))
        s.run(
            f"control {ref}",
            d / "control.json",
            ["control", f"data={corpus}", f"planner={ref}", p, f"out={d}"],
        )
    report = out / "report"
    s.run(
        "report",
        None,
        ["report", f"runs=[{','.join(runs)}]", f"refs=[{','.join(refs)}]", f"out={report}"],
    )
    total = time.time() - s.t0
    print(
        f"[demo {total:6.0f}s] done. Stage times (s): "
        + ", ".join(f"{k} {v:.0f}" for k, v in s.timings.items())
    )
    print(f"report: {report / 'report.md'}\ncorpus: {corpus}\nruns: {out / 'runs'}")
    print((report / "report.md").read_text())
    return report / "report.md"
