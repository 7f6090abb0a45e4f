"""Control on single-task environments (LeWM's four, or any `SingleTaskSuite`) with LeWM's
evaluation protocol.

    jepax control run=runs/tworoom/jepax data=data/tworoom out=runs/tworoom/jepax/eval
    jepax control data=data/tworoom planner=random out=runs/tworoom/random

(`jepax control` picks this protocol when the corpus's suite is a single-task one:
`Suite.config("control")`.)

Protocol (LeWM's `config/eval/*.yaml` and stable-worldmodel 0.1.1's
`World.evaluate(dataset=...)`): each scenario is a test-split episode and a start step; the
simulator is restored to that step's state, the goal image is the frame `goal_offset` env steps
later (25), and the env's own success test is set to that later state (`LeWMEnv.set_goal`: the
counterpart of LeWM's `_set_goal_state` / `set_target_pos` / `set_target_qpos` callables). The
controller has `budget` env steps (50): CEM (300 samples x 30 iterations, top 30) plans
`horizon` = 5 blocks of `action_block` = 5 env actions, the first `receding_horizon` = 5 blocks
are executed, then it replans. A scenario succeeds if the env's predicate holds after any step
(LeWM ORs `terminated` over the run). N = 150 scenarios per method, drawn by a seeded rule from
the corpus alone, so every method sees the same ones and `jepax stats` pairs them (McNemar).

The corpus rows are `frameskip` (5) env steps apart, so the goal offset and the budget must be
multiples of it; planning uses the corpus's action layout (action_block = frameskip, action_dim
= the env's).

Reference rows: `planner=random`, and `planner=expert`, which replays the data's own recorded
actions from the start row for the budget (what the collection policy did from there).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from jepax.data.corpus import open_corpus, write_json_atomic
from jepax.envs.scenarios import Scenario
from jepax.envs.suites import Suite, suite_name
from jepax.errors import UsageError
from jepax.eval.control.config import ControlRunConfig
from jepax.eval.control.mpc import (
    MPCRun,
    ScenarioRows,
    drive,
    executes_clipped,
    keep_record,
    make_planner,
    outcome,
)
from jepax.eval.probes.encode import pick_device
from jepax.identity import check_evaluable, corpus_fingerprint


@dataclass
class LeWMScenarioConfig:
    n: int = 150
    """Scenarios per method (LeWM's paper protocol: 150 paired episodes)."""
    seed: int = 0
    """Seed of the draw; the same seed gives every method the same scenarios."""
    split: str = "test"
    """Corpus split the source episodes come from."""
    goal_offset: int = 25
    """Env steps from the start state to the goal state (LeWM: 25)."""
    budget: int = 50
    """Env steps the controller may take (LeWM: 50)."""
    unsolved_only: bool = False
    """Draw only scenarios whose start state does not already meet the goal (checked in the
    env: restore, set the goal, test its predicate). Off by default (LeWM's protocol counts
    such starts as successes); a stricter variant where goals 25 steps ahead are often met at
    the start (Cube)."""


@dataclass
class LeWMControlConfig(ControlRunConfig):
    """`jepax control` on a single-task corpus (Push-T, Two-Room, Cube, Reacher, ...; LeWM's
    protocol)."""

    suite: str | None = None
    """The environment (default: the corpus's)."""
    scenarios: LeWMScenarioConfig = field(default_factory=LeWMScenarioConfig)
    harness: str = "jepax"
    """Who runs the scenarios: ``jepax`` (this module's MPC loop) | ``swm`` (stable-worldmodel
    0.1.1's own `World.evaluate` with its `WorldModelPolicy` and `CEMSolver` on the exported
    model; Push-T and Two-Room, ``planner=cem_lewm history=1``;
    `jepax.eval.control.swm_harness`). Both draw the same scenarios."""


def start_and_goal_states(corpus: Path, manifest: dict, sc: Scenario):
    """The `sim_state` rows of a scenario's start and goal."""
    e = manifest["episodes"][sc.episode]
    with h5py.File(corpus / manifest["shards"][e["shard"]]["file"], "r") as h:
        o = e["offset"]
        return h["sim_state"][o + sc.start_row], h["sim_state"][o + sc.goal_row]


def run_lewm_scenario(
    sc: Scenario,
    rows: ScenarioRows,
    env,
    planner,
    history: int,
    receding: int,
    record: bool = False,
    reset_seed: int = 0,
) -> dict:
    """One scenario in `env` (a LeWMEnv) with `planner` (a Planner, or "expert" to replay the
    recorded actions); returns its outcome record (with the executed frames when `record`)."""
    return run_lewm_scenarios(
        [sc], [rows], [env], planner, history, receding, [record], reset_seed
    )[0]


def run_lewm_scenarios(
    scs: list[Scenario],
    rows: list[ScenarioRows],
    envs: list,
    planner,
    history: int,
    receding: int,
    record: list[bool],
    reset_seed: int = 0,
) -> list[dict]:
    """Scenarios side by side, scenario i in `envs[i]` (distinct LeWMEnvs), planned together by
    `mpc_batch`; returns their outcome records in order.

    Every scenario starts from an env reset with `reset_seed` and then restored to its start
    state, as stable-worldmodel's `World.evaluate` resets before its restore callables: what
    the restore does not set (Push-T's physics space and its contact state) is then the same
    whichever scenarios the env ran before.

    A planner that searches unclipped actions (``search.clip=false``: ``planner=cem_lewm``) has
    its actions executed as they come, as stable-worldmodel's `World` executes its solver's
    (Two-Room clamps them to [-1, 1] itself, Push-T moves its target by 100 px per unit
    whatever the size); any other planner's are clipped to [-1, 1] (a no-op where it searched
    within them)."""
    clip = executes_clipped(planner)
    success, at_start, first, steps, runs = [], [], [], [], []
    for i, (sc, r, env) in enumerate(zip(scs, rows, envs, strict=True)):
        env.reset(reset_seed)
        env.restore(r.state)
        env.set_goal(r.goal_state)
        # A start already within the goal's tolerance counts, as in LeWM; recorded, since on
        # slow data (Cube: the cube rests while the arm approaches) many 25-step goals are met
        # at the start.
        at_start.append(env.success())
        success.append(at_start[-1])
        first.append(0 if at_start[-1] else None)  # env steps to the first success
        steps.append(0)

        def execute(chunk: np.ndarray, i: int = i, env=env) -> np.ndarray:
            for a in chunk.reshape(-1, env.action_dim):
                env.step(np.clip(a, -1.0, 1.0) if clip else a)
                steps[i] += 1
                if env.success() and first[i] is None:  # LeWM ORs the predicate over steps
                    success[i], first[i] = True, steps[i]
            return env.frame()

        runs.append(
            MPCRun(sc.id, r.goal_frame, list(r.frames), list(r.actions), sc.budget_rows, execute)
        )
    drive(planner, runs, [r.recorded for r in rows], history, receding)
    return [
        outcome(
            sc,
            success[i],
            run.frames,
            len(r.frames),
            run.plan_times,
            rec,
            solved_at_start=at_start[i],
            success_step=first[i],
            final_state=np.asarray(envs[i].sim_state(), np.float64).tolist(),
        )
        for i, (sc, r, run, rec) in enumerate(zip(scs, rows, runs, record, strict=True))
    ]


def evaluate_lewm_control(c: LeWMControlConfig, env_suite: Suite, log=print) -> dict:
    """LeWM's control protocol on the corpus `c.data` of `env_suite` (resolved by the command
    layer: `c.suite`, else the corpus's); the control.json record."""
    if c.harness not in ("jepax", "swm"):
        raise UsageError(f"harness must be jepax or swm, got {c.harness!r}")
    corpus = Path(c.data)
    m = open_corpus(corpus)
    suite = suite_name(m)
    if env_suite.name != suite:
        raise UsageError(f"{corpus} was collected in {suite!r}, not suite={env_suite.name!r}")
    if c.planner.dynamics != "model" or c.planner.cost != "latent":
        raise UsageError(
            f"planner.dynamics={c.planner.dynamics} planner.cost={c.planner.cost} are rungs of "
            f"the tabletop ladder (a restored tabletop simulator); {corpus} is a {suite} corpus: "
            "plan with planner.dynamics=model planner.cost=latent"
        )
    layout = m["action"]
    if c.planner.action_block != layout["frameskip"]:
        log(
            f"control: planner.action_block {c.planner.action_block} -> the corpus's frameskip "
            f"{layout['frameskip']}"
        )
    c.planner.action_block, c.planner.action_dim = layout["frameskip"], layout["dim"]
    env = env_suite.make_env(image_size=m["image_size"], seed=c.scenarios.seed)
    envs = [env]  # one per scenario of a batch, made as the batch needs them
    if c.harness == "swm":
        from jepax.eval.control.swm_harness import check_swm_harness

        try:
            check_swm_harness(c, env)
        except UsageError:
            env.close()
            raise

    try:  # the envs are closed however this ends (an EGL context must not outlive its env)

        def unsolved(sc: Scenario) -> bool:
            start, goal = start_and_goal_states(corpus, m, sc)  # no frames: a cheap check
            env.restore(start)
            env.set_goal(goal)
            return not env_suite.success(env)

        scenarios = env_suite.sample_scenarios(
            corpus, m, c.scenarios, accept=unsolved if c.scenarios.unsolved_only else None
        )
        device = pick_device(c.device)
        if c.run and c.planner.name not in ("random", "expert"):
            check_evaluable(c.run, c.data, c.allow_partial)
        if c.harness == "swm":
            from jepax.eval.control.swm_harness import evaluate_in_swm

            t0 = time.time()
            records, harness = evaluate_in_swm(c, corpus, m, scenarios, env, device, log)
            return _record(c, m, suite, records, device, 1, harness, 1, t0, log)
        planner, history, receding, settings = make_planner(
            c.planner, c.run, device, c.history, m["image_size"]
        )
        model = getattr(getattr(planner, "cost", None), "model", None)
        if model is not None and model.cfg.action_dim != layout["chunk_dim"]:
            raise UsageError(
                f"the model's action encoder takes {model.cfg.action_dim}-wide chunks, the "
                f"corpus's are {layout['chunk_dim']} ({layout['frameskip']} x {layout['dim']})"
            )
        batch = 1 if planner == "expert" else c.batch
        records, video_dir, t0 = [], Path(c.out) / "videos", time.time()
        label = f"{c.planner.name} ({suite})"
        for first in range(0, len(scenarios), batch):
            group = scenarios[first : first + batch]
            while len(envs) < len(group):
                envs.append(env_suite.make_env(image_size=m["image_size"], seed=c.scenarios.seed))
            rows = [ScenarioRows(corpus, m, sc, history) for sc in group]
            recs = run_lewm_scenarios(
                group,
                rows,
                envs[: len(group)],
                planner,
                history,
                receding,
                [first + k < c.videos for k in range(len(group))],
                reset_seed=c.scenarios.seed,
            )
            for sc, r, rec in zip(group, rows, recs, strict=True):
                video = video_dir / f"scenario{sc.id:03d}.gif"
                keep_record(rec, records, r.goal_frame, video, len(scenarios), label, t0, log)
    finally:
        for e in envs:
            e.close()
    return _record(c, m, suite, records, device, history, settings, batch, t0, log)


def _record(c, m, suite, records, device, history, settings, batch, t0, log) -> dict:
    """The control.json record of a LeWM-protocol evaluation's scenario `records`."""
    from omegaconf import OmegaConf

    rate = float(np.mean([r["success"] for r in records]))
    at_start = None
    if all("solved_at_start" in r for r in records):  # swm's harness does not test the start
        at_start = float(np.mean([r["solved_at_start"] for r in records]))
        if at_start > 0:
            log(
                f"control ({suite}): {at_start:.0%} of the scenarios start within the goal's "
                "tolerance (they count as successes, as in LeWM's protocol)"
            )
    plan_s = [t for r in records for t in r.get("plan_s", [])]
    protocol = {
        "planner": c.planner.name,
        "harness": c.harness,
        "suite": suite,
        "scenarios": OmegaConf.to_container(OmegaConf.structured(c.scenarios)),
        "data": str(Path(c.data).resolve()),
        "device": device,
        "history": history,
        "planner_settings": OmegaConf.to_container(OmegaConf.structured(c.planner))
        if c.harness == "swm"
        else settings,
        "plan_batch": batch,
    }
    if c.harness == "swm":
        protocol["swm"] = settings
    if c.run:
        protocol["run"] = str(Path(c.run).resolve())
    out = {
        "corpus_fingerprint": corpus_fingerprint(m),
        "success": {"overall": rate, suite: rate},
        "success_pooled": rate,
        "solved_at_start": at_start,
        "n_scenarios": len(records),
        "median_plan_s": statistics.median(plan_s) if plan_s else None,
        "scenarios": [{k: v for k, v in r.items() if k != "plan_s"} for r in records],
        "protocol": protocol,
        "wall_s": time.time() - t0,
    }
    if at_start is None:
        del out["solved_at_start"]
    return out


def run_lewm_control(c: LeWMControlConfig, suite: Suite, log=print) -> Path:
    """`evaluate_lewm_control`, written to ``<c.out>/control.json``; its path."""
    out = Path(c.out)
    out.mkdir(parents=True, exist_ok=True)
    result = evaluate_lewm_control(c, suite, log)
    path = out / "control.json"
    write_json_atomic(path, result)
    log(
        f"control ({c.planner.name}, {result['protocol']['suite']}): success "
        f"{result['success_pooled']:.3f} over {result['n_scenarios']} scenarios"
    )
    return path
