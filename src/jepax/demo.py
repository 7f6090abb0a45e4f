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

from pathlib import Path

from jepax.data.corpus import read_manifest
from jepax.stages import Stages

LEWM_ARMS = ["visual", "jepax", "shuffle"]
"""Arms of `jepax demo suite=<env>` unless `arms=` is given."""


def run_lewm_demo(suite: str, preset: str, out: str, arms: list[str], fresh: bool, seed: int):
    """`jepax demo suite=<pusht|tworoom|cube|reacher>`: collect -> train each arm -> latents,
    forecast (single-task residual protocol), decode -> control with LeWM's protocol (CEM) and
    the random / expert references -> report (Tables 1-2 layout)."""
    s = Stages.start(out, fresh)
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
    s = Stages.start(out, fresh)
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
