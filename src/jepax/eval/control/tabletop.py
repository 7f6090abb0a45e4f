"""Closed-loop control evaluation in the simulator (paper Section 4 "Deployment", Appendix A).

For every scenario (`jepax.envs.tabletop.scenarios`: whole subtask segments, or LeWM's goal
offset) the simulator is restored to the scenario's start state, the goal image is its goal
row's frame, and an MPC loop plans with the deployed visual world model: each plan covers
`horizon` macro-steps, the first `receding_horizon` of them (all 5 = 25 environment actions by
default) are executed open loop, and planning repeats from the resulting observation until the
scenario's budget of rows is spent. Success is a test on the executed physical trajectory
(the family's predicate, or the goal-offset pose test), never a latent distance; it is
evaluated after every executed chunk, and both readings are recorded: `any` (the first chunk
after which it holds) and `end` (the state at the end of the budget).

Rungs of a ladder, in the same harness and on the same scenarios, separate "the planner or
protocol cannot solve this" from "the model is not good enough":
- `planner=expert` replays the source episode's recorded expert actions from the start row for
  the same budget (restore + replay is exact): what the data's own expert achieved;
- `planner.dynamics=sim` with `planner.cost=state | pixels | latent` plans with the simulator
  itself (`jepax.eval.control.sim_rollout`): the search's ceiling under each cost;
- `planner.dynamics=model` (`cost=latent`, the default): the world model, as deployed;
- `planner=random`: uniform random actions, the floor.
"""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np

from jepax.data.batch import ACTION_DIM, CHUNK
from jepax.data.corpus import check_finite, open_corpus, write_json_atomic
from jepax.envs.scenarios import Scenario
from jepax.envs.tabletop.env import TabletopEnv
from jepax.envs.tabletop.scenarios import sample_scenarios
from jepax.envs.tabletop.tasks import get_config
from jepax.envs.tabletop.tasks.base import Scenario as TaskScenario
from jepax.errors import UsageError
from jepax.eval.control.mpc import MPCRun, ScenarioRows, drive, keep_record, make_planner, outcome
from jepax.eval.probes.encode import pick_device
from jepax.identity import check_evaluable, corpus_fingerprint
from jepax.plan.config import check_planner_config
from jepax.stats import format_rate, success_summary

GOAL_STATE_KEYS = ("obj_pos", "obj_rot", "ee_pos", "ee_open")
"""The goal row's privileged state kept for the state cost and the goal-offset test."""


class TabletopScenarioRows(ScenarioRows):
    """`ScenarioRows` with the tabletop's goal: the goal row's object poses, tool centre and
    finger opening (`GOAL_STATE_KEYS`, rotations as (K, 3, 3)) and the task goal of its
    episode (``task``); the start state and the recorded chunks checked finite."""

    def read_goal(self, h: h5py.File, episode: dict, sc: Scenario) -> None:
        o = episode["offset"]
        self.goal_state = {k: h[k][o + sc.goal_row] for k in GOAL_STATE_KEYS}
        k = self.goal_state["obj_rot"].shape[0]
        self.goal_state["obj_rot"] = self.goal_state["obj_rot"].reshape(k, 3, 3)
        goal = json.loads(h["goal"][episode["index"]])
        self.task = TaskScenario([], {k: np.asarray(v) for k, v in goal.items()})
        check_finite(self.path, "sim_state", self.state[None], o + sc.start_row)
        check_finite(self.path, "action", np.asarray(self.recorded), o + sc.start_row)


def success_test(sc: Scenario, data: TabletopScenarioRows, protocol: str) -> Callable[[dict], bool]:
    """The scenario's success test on an executed trajectory (a `StepLog.arrays()` dict, read at
    its last step): the family's predicate (subtask protocol) or the goal-offset pose test."""
    cfg = get_config(sc.config)
    if protocol == "goal_offset":
        from jepax.envs.tabletop.goal_offset import offset_success

        goal = {"obj_pos": data.goal_state["obj_pos"][0], "obj_rot": data.goal_state["obj_rot"][0]}
        asset = cfg.assets[0]
        return lambda traj: offset_success(traj, goal, asset, sc.family)
    return lambda traj: bool(cfg.success(traj, data.task, sc.family))


def success_readings(test: Callable[[dict], bool], traj: dict, stopped: bool) -> dict:
    """Both readings of a scenario's success from its executed trajectory (one entry per env
    step, the restored state first): `success_chunk`, the first executed chunk (1-based) after
    which `test` holds, or None; `success_any`; `success_end`, the test at the end of the
    budget (None when the scenario was stopped at its first success: `stopped`, which also
    says that first success is its last executed chunk)."""
    chunks = (len(traj["tcp"]) - 1) // CHUNK
    if stopped:  # the stop test ran after every chunk and first held after the last one
        first = chunks
    else:
        first = next(
            (
                k
                for k in range(1, chunks + 1)
                if test({key: v[: 1 + CHUNK * k] for key, v in traj.items()})
            ),
            None,
        )
    return {
        "success_any": first is not None,
        "success_end": None if stopped else bool(chunks > 0 and test(traj)),
        "success_chunk": first,
    }


def run_scenario(
    sc: Scenario,
    data: TabletopScenarioRows,
    env: TabletopEnv,
    planner,
    history: int,
    receding: int,
    record: bool = False,
    protocol: str = "subtask",
    success_at: str = "any",
    stop_at_success: bool = False,
) -> dict:
    """Run one scenario; returns its outcome record (and frames when `record`)."""
    return run_scenarios(
        [sc],
        [data],
        [env],
        planner,
        history,
        receding,
        [record],
        protocol,
        success_at,
        stop_at_success,
    )[0]


def run_scenarios(
    scs: list[Scenario],
    datas: list[TabletopScenarioRows],
    envs: list[TabletopEnv],
    planner,
    history: int,
    receding: int,
    record: list[bool],
    protocol: str = "subtask",
    success_at: str = "any",
    stop_at_success: bool = False,
) -> list[dict]:
    """Run scenarios side by side, scenario i in `envs[i]` (distinct simulators), planned
    together by `jepax.eval.control.mpc.mpc_batch`; returns their outcome records in order,
    each with both success readings (`success_readings`) and `success` the `success_at` one."""
    check_success_settings(success_at, stop_at_success)
    tests = [success_test(sc, data, protocol) for sc, data in zip(scs, datas, strict=True)]
    for data, env in zip(datas, envs, strict=True):
        env.set_state(data.state)
    runs = [
        MPCRun(
            sc.id,
            data.goal_frame,
            list(data.frames),
            list(data.actions),
            sc.budget_rows,
            _executor(env),
            stop=(lambda env=env, t=test: t(env.log.arrays())) if stop_at_success else None,
            sim_state=env.get_state,
            goal={"config": sc.config, "frame": data.goal_frame, "state": data.goal_state},
        )
        for sc, data, env, test in zip(scs, datas, envs, tests, strict=True)
    ]
    # Expert: the recorded episode from the start row, for the same budget as every planner.
    drive(planner, runs, [d.recorded for d in datas], history, receding)
    out = []
    for sc, data, env, run, rec, test in zip(scs, datas, envs, runs, record, tests, strict=True):
        readings = success_readings(test, env.log.arrays(), run.stopped)
        success = readings["success_any"] if success_at == "any" else readings["success_end"]
        out.append(
            outcome(sc, success, run.frames, len(data.frames), run.plan_times, rec, **readings)
        )
    return out


SUCCESS_AT = ("any", "end")


def check_success_settings(success_at: str, stop_at_success: bool) -> None:
    """ValueError naming the setting when the success reading or early stop is inconsistent."""
    if success_at not in SUCCESS_AT:
        raise ValueError(f"control.success_at must be one of {SUCCESS_AT}, got {success_at!r}")
    if stop_at_success and success_at != "any":
        raise ValueError(
            "stop_at_success=true needs success_at=any (the end reading is then not run)"
        )


def _executor(env: TabletopEnv) -> Callable[[np.ndarray], np.ndarray]:
    def execute(chunk: np.ndarray) -> np.ndarray:
        env.step_chunk(chunk.reshape(CHUNK, ACTION_DIM))
        return env.render()

    return execute


def rung_label(protocol: dict) -> str:
    """A control result's rung of the ladder: expert, random, sim+state, sim+pixels,
    sim+latent, model+latent (older results: their planner name)."""
    name = protocol.get("planner", "?")
    if name in ("expert", "random"):
        return name
    ps = protocol.get("planner_settings") or {}
    return f"{ps.get('dynamics', 'model')}+{ps.get('cost', 'latent')}"


def check_control_inputs(c, manifest: dict) -> None:
    """Refuse, before anything runs, a control config the corpus cannot serve. (A LeWM-env
    corpus never reaches this harness: its pipeline's harness refuses the simulator rungs.)"""
    p = c.planner
    if getattr(p, "dynamics", "model") == "sim" and p.name not in ("cem", "zcem"):
        raise UsageError(f"planner.dynamics=sim is a rung of cem or zcem, not planner={p.name}")
    try:
        if p.name != "expert":
            check_planner_config(p)
        check_success_settings(c.success_at, c.stop_at_success)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if c.workers < 1:
        raise UsageError(f"workers must be >= 1, got {c.workers}")


def evaluate_control(c, log=print) -> dict:
    """Run `jepax control` from its `jepax.eval.control.config.ControlConfig`."""
    corpus = Path(c.data)
    m = open_corpus(corpus)
    check_control_inputs(c, m)
    sp = c.scenarios
    try:
        scenarios = sample_scenarios(
            corpus,
            sp.per_family,
            sp.seed,
            sp.split,
            list(sp.families) or None,
            sp.protocol,
            sp.goal_offset,
        )
    except ValueError as e:
        raise UsageError(f"{corpus}: {e}") from None
    if not scenarios:
        raise UsageError(f"{corpus}: no {sp.split}-split segment the expert completed")
    device = pick_device(c.device)
    if c.run and c.planner.name not in ("random", "expert"):
        check_evaluable(c.run, c.data, c.allow_partial)
    camera = m.get("camera", "front")
    planner, history, receding, settings = make_planner(
        c.planner, c.run, device, c.history, m["image_size"], camera, c.workers
    )
    name = c.planner.name
    protocol = {
        "planner": name,
        "scenarios": {
            "per_family": sp.per_family,
            "seed": sp.seed,
            "split": sp.split,
            "protocol": sp.protocol,
            **({"goal_offset": sp.goal_offset} if sp.protocol == "goal_offset" else {}),
        },
        "success_at": c.success_at,
        "stop_at_success": bool(c.stop_at_success),
        "camera": camera,
        "data": str(corpus.resolve()),
        "device": device,
        "history": history,
        "planner_settings": settings,
    }
    protocol["rung"] = rung_label(protocol)
    if c.run:
        protocol["run"] = str(Path(c.run).resolve())
    batch = 1 if planner == "expert" else c.batch
    protocol["plan_batch"] = batch
    if c.planner.dynamics == "sim":
        protocol["workers"] = c.workers
    envs: dict[tuple[str, int], TabletopEnv] = {}  # (configuration, slot in the batch)
    records = []
    video_dir = Path(c.out) / "videos"
    t_start = time.time()
    try:
        for first in range(0, len(scenarios), batch):
            group = scenarios[first : first + batch]
            slots = []
            for slot, sc in enumerate(group):
                key = (sc.config, slot)
                if key not in envs:
                    envs[key] = TabletopEnv(
                        get_config(sc.config).asset_names, m["image_size"], camera=camera
                    )
                slots.append(envs[key])
            datas = [TabletopScenarioRows(corpus, m, sc, history) for sc in group]
            recs = run_scenarios(
                group,
                datas,
                slots,
                planner,
                history,
                receding,
                [first + k < c.videos for k in range(len(group))],
                sp.protocol,
                c.success_at,
                c.stop_at_success,
            )
            for sc, data, rec in zip(group, datas, recs, strict=True):
                video = video_dir / f"scenario{sc.id:03d}-{sc.family}.gif"
                keep_record(
                    rec, records, data.goal_frame, video, len(scenarios), name, t_start, log
                )
            later = {sc.config for sc in scenarios[first + batch :]}
            for key in [k for k in envs if k[0] not in later]:  # a configuration done with
                envs.pop(key).close()
    finally:
        for env in envs.values():
            env.close()
        close = getattr(getattr(planner, "cost", None), "close", None)
        if close is not None:
            close()
    plan_s = [t for r in records for t in r["plan_s"]]
    return {
        "corpus_fingerprint": corpus_fingerprint(m),
        **success_rates(records),
        "n_scenarios": len(records),
        "median_plan_s": statistics.median(plan_s) if plan_s else None,
        "scenarios": [{k: v for k, v in r.items() if k != "plan_s"} for r in records],
        "protocol": protocol,
        "wall_s": time.time() - t_start,
    }


def success_rates(records: list[dict], key: str = "success") -> dict:
    """The result's rates: `success` (per family and `overall`, the mean over families, as the
    paper's tables), `success_pooled`, and `rates`: per family and pooled, k, N and the 95 %
    Wilson interval, for the chosen reading and, where recorded, for both (`readings`)."""
    families = sorted({r["family"] for r in records})

    def summaries(field: str) -> dict | None:
        if any(r.get(field) is None for r in records):
            return None  # not measured (e.g. the end reading of a run stopped at success)
        out = {
            f: success_summary([r[field] for r in records if r["family"] == f]) for f in families
        }
        out["pooled"] = success_summary([r[field] for r in records])
        return out

    chosen = summaries(key)
    per_family = {f: chosen[f]["rate"] for f in families}
    readings = {}
    for reading in ("any", "end"):
        if all(f"success_{reading}" in r for r in records):
            readings[reading] = summaries(f"success_{reading}")
    return {
        "success": {"overall": float(np.mean(list(per_family.values()))), **per_family},
        "success_pooled": chosen["pooled"]["rate"],
        "rates": chosen,
        **({"readings": readings} if readings else {}),
    }


def run_control(c, log=print) -> Path:
    out = Path(c.out)
    out.mkdir(parents=True, exist_ok=True)
    result = evaluate_control(c, log)
    path = out / "control.json"
    write_json_atomic(path, result)
    rates = result["rates"]
    fam = "  ".join(f"{k} {format_rate(v)}" for k, v in rates.items() if k != "pooled")
    log(f"control ({result['protocol']['rung']}, success_at={c.success_at}): {fam}")
    log(f"control pooled: {format_rate(rates['pooled'])}")
    return path
