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
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
import torch

from jepax.atomic import atomic_path
from jepax.data.batch import ACTION_DIM, CHUNK
from jepax.data.corpus import check_finite, open_corpus, write_json_atomic
from jepax.envs.scenarios import Scenario
from jepax.envs.tabletop.env import TabletopEnv
from jepax.envs.tabletop.scenarios import sample_scenarios
from jepax.envs.tabletop.tasks import get_config
from jepax.envs.tabletop.tasks.base import Scenario as TaskScenario
from jepax.errors import UsageError
from jepax.eval.probes.encode import load_deployed, pick_device
from jepax.eval.stats import format_rate, success_summary
from jepax.identity import check_evaluable, corpus_fingerprint
from jepax.plan.config import PlannerConfig, check_planner_config
from jepax.plan.factory import build_planner

GOAL_STATE_KEYS = ("obj_pos", "obj_rot", "ee_pos", "ee_open")
"""The goal row's privileged state kept for the state cost and the goal-offset test."""


class _ScenarioData:
    """What one scenario needs from the corpus: start state, history, goal frame and goal state,
    the task goal, and the recorded expert chunks from the start row over the whole budget."""

    def __init__(self, corpus: Path, manifest: dict, sc: Scenario, history: int):
        e = manifest["episodes"][sc.episode]
        first = max(0, sc.start_row - history + 1)
        # The expert's recorded chunks over the budget, as far as its episode goes (the last
        # row of an episode has no action).
        last = min(sc.start_row + sc.budget_rows, e["length"] - 1)
        with h5py.File(corpus / manifest["shards"][e["shard"]]["file"], "r") as h:
            o = e["offset"]
            self.state = h["sim_state"][o + sc.start_row]
            self.frames = list(h["pixels"][o + first : o + sc.start_row + 1])
            self.actions = list(h["action"][o + first : o + sc.start_row])
            self.goal_frame = h["pixels"][o + sc.goal_row]
            self.goal_state = {k: h[k][o + sc.goal_row] for k in GOAL_STATE_KEYS}
            self.expert_actions = h["action"][o + sc.start_row : o + last]
            goal = json.loads(h["goal"][e["index"]])
        k = self.goal_state["obj_rot"].shape[0]
        self.goal_state["obj_rot"] = self.goal_state["obj_rot"].reshape(k, 3, 3)
        path = corpus / manifest["shards"][e["shard"]]["file"]
        check_finite(path, "sim_state", self.state[None], o + sc.start_row)
        check_finite(path, "action", np.asarray(self.expert_actions), o + sc.start_row)
        self.task = TaskScenario([], {k: np.asarray(v) for k, v in goal.items()})


def success_test(sc: Scenario, data: _ScenarioData, protocol: str) -> Callable[[dict], bool]:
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


@dataclass
class MPCRun:
    """One scenario's controller in a (batched) MPC loop.

    Attributes:
        seed: the planner's seed for this scenario (its id).
        goal_frame: (S, S, 3) uint8 goal image.
        frames: observed (S, S, 3) frames so far, extended in place.
        actions: (A,) chunks taken between them, extended in place.
        budget_rows: chunks this scenario may execute.
        execute: runs one (A,) chunk in this scenario's simulator, returns the next frame.
        plan_times: wall time of each of its plans (s; a batched plan's time is shared equally
            by the scenarios planned in it).
        done: chunks executed so far.
        stop: called after every executed chunk; True ends the scenario early (its first
            success, with `control.stop_at_success`). None: run the whole budget.
        stopped: whether `stop` ended it.
        sim_state: the scenario simulator's current state (`TabletopEnv.get_state`), for the
            simulator rungs; None where there is none.
        goal: what a simulator-rung cost compares against (`jepax.eval.control.sim_rollout`).
    """

    seed: int
    goal_frame: np.ndarray
    frames: list[np.ndarray]
    actions: list[np.ndarray]
    budget_rows: int
    execute: Callable[[np.ndarray], np.ndarray]
    plan_times: list[float] = field(default_factory=list)
    done: int = 0
    stop: Callable[[], bool] | None = None
    stopped: bool = False
    sim_state: Callable[[], np.ndarray] | None = None
    goal: dict | None = None

    @property
    def finished(self) -> bool:
        return self.stopped or self.done >= self.budget_rows

    def step(self, chunk: np.ndarray) -> None:
        """Execute one (A,) chunk, record its frame, and check the stop test."""
        self.frames.append(self.execute(chunk))
        self.actions.append(np.asarray(chunk, np.float32))
        self.done += 1
        if self.stop is not None and self.stop():
            self.stopped = True


def drive(planner, runs: list[MPCRun], recorded: list, history: int, receding: int) -> None:
    """The controllers of `runs`: planner "expert" replays each run's `recorded` chunks, any
    other planner runs `mpc_batch`. Extends every run's frames in place."""
    if planner == "expert":
        for run, chunks in zip(runs, recorded, strict=True):
            for chunk in chunks[: run.budget_rows]:
                if run.finished:
                    break
                run.step(chunk)
    else:
        mpc_batch(planner, runs, history, receding)


def mpc_batch(planner, runs: list[MPCRun], history: int, receding: int) -> None:
    """Receding-horizon MPC of several scenarios at once, shared by the tabletop and the
    LeWM-environment harnesses.

    Every round plans all unfinished scenarios in one batched call (B scenarios x S candidates
    through the world model together), then steps each scenario's own simulator through the
    plan's first `receding` chunks. Each scenario draws its candidates from its own generator
    (``Planner.reset`` with one seed per scenario), so with a batch-invariant cost a batch gives
    exactly the plans a batch of one gives (tests/eval/control/test_control_batch.py); a world
    model's batched matrix products round differently in the last bits (measured in
    docs/results.md). Scenarios whose observed history is shorter (a start near an episode's
    first row) are planned in their own group, since a batch shares one history length.
    """
    planner.reset(seed=[r.seed for r in runs])
    generators = list(planner.row_generators)
    bind = getattr(getattr(planner, "cost", None), "bind", None)  # the simulator rungs' cost
    while True:
        active = [i for i, r in enumerate(runs) if not r.finished]
        if not active:
            return
        groups: dict[int, list[int]] = {}
        for i in active:
            groups.setdefault(min(history, len(runs[i].frames)), []).append(i)
        for h0, idx in groups.items():
            obs = torch.from_numpy(np.stack([np.stack(runs[i].frames[-h0:]) for i in idx]))
            goal = torch.from_numpy(np.stack([runs[i].goal_frame for i in idx]))
            hist = None
            if h0 > 1:
                hist = torch.from_numpy(
                    np.stack([np.stack(runs[i].actions[-(h0 - 1) :]) for i in idx])
                )
            planner.row_generators = [generators[i] for i in idx]
            if bind is not None:
                bind([runs[i] for i in idx])
            t0 = time.perf_counter()
            result = planner.plan(obs, goal, hist)
            dt = (time.perf_counter() - t0) / len(idx)
            plans = result.actions[:, :receding].cpu().numpy()
            for k, i in enumerate(idx):
                r = runs[i]
                r.plan_times.append(dt)
                for chunk in plans[k]:
                    if r.finished:
                        break
                    r.step(chunk)


def outcome(
    sc: Scenario, success: bool, frames: list, n_given: int, plan_times, record: bool, **extra
) -> dict:
    """A scenario's record: the scenario, success, executed rows and plans (`n_given` of
    `frames` were the observed history); the executed frames too when `record`."""
    out = {
        **sc.to_json(),
        "success": bool(success),
        **extra,
        "rows": len(frames) - n_given,
        "plans": len(plan_times),
        "plan_s": plan_times,
    }
    if record:
        out["frames"] = frames[n_given - 1 :]
    return out


def keep_record(
    rec: dict, records: list, goal_frame, video: Path, n: int, label: str, t0: float, log=print
) -> None:
    """Append `rec` to `records`, writing its GIF to `video` when it carries frames, and log
    progress every tenth of the `n` scenarios."""
    if "frames" in rec:
        video.parent.mkdir(parents=True, exist_ok=True)
        write_video(video, rec.pop("frames"), goal_frame)
    records.append(rec)
    i = len(records)
    if i % max(1, n // 10) == 0 or i == n:
        done = np.mean([r["success"] for r in records])
        log(
            f"control {label}: {i}/{n} scenarios, success so far {done:.2f} "
            f"({time.time() - t0:.0f}s)"
        )


def run_scenario(
    sc: Scenario,
    data: _ScenarioData,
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
    datas: list[_ScenarioData],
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
    together by `mpc_batch`; returns their outcome records in order, each with both success
    readings (`success_readings`) and `success` the `success_at` one."""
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
    drive(planner, runs, [d.expert_actions for d in datas], history, receding)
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


def write_video(path: Path, frames: list[np.ndarray], goal: np.ndarray, fps: int = 4) -> Path:
    """A GIF of the executed frames, each shown beside the goal image."""
    import imageio.v2 as imageio

    side = [
        np.concatenate([f, np.full((f.shape[0], 2, 3), 255, np.uint8), goal], 1) for f in frames
    ]
    with atomic_path(path) as tmp:
        imageio.mimsave(tmp, side, duration=1000 / fps, loop=0)
    return path


def make_planner(
    planner_cfg,
    run: str | None,
    device: str,
    history: int,
    image_size: int,
    camera: str = "front",
    workers: int = 1,
):
    """The MPC planner for a planner config: (planner | "expert", history, receding, settings).

    `planner_cfg` is a `PlannerConfig` or a dict of its fields (as stored in control.json).
    ``dynamics=sim`` builds the same solver over a `SimulatorCost` (frames rendered at
    `image_size` by `camera`, candidates over `workers` processes).
    """
    from omegaconf import OmegaConf

    cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(PlannerConfig), planner_cfg))
    settings = OmegaConf.to_container(OmegaConf.structured(cfg))
    if cfg.name == "expert":
        return "expert", 1, 0, settings
    if cfg.name == "random":
        return build_planner(cfg), 1, cfg.receding_horizon, settings
    if cfg.dynamics == "sim":
        return (
            _sim_planner(cfg, run, device, image_size, camera, workers),
            1,
            cfg.receding_horizon,
            settings,
        )
    if not run:
        raise UsageError(f"jepax control planner={cfg.name} needs run=<run dir>")
    model = _deployed(run, device, image_size)
    return (
        build_planner(cfg, model),
        min(history, model.cfg.history),
        cfg.receding_horizon,
        settings,
    )


def _deployed(run: str, device: str, image_size: int):
    model = load_deployed(run, device)
    if image_size != model.cfg.vision.image_size:
        raise UsageError(
            f"the corpus has {image_size} px frames, the model expects "
            f"{model.cfg.vision.image_size} px"
        )
    return model


def _sim_planner(cfg: PlannerConfig, run, device, image_size: int, camera: str, workers: int):
    """CEM / z-CEM with the simulator as its dynamics (a ceiling rung of the ladder)."""
    from jepax.eval.control.sim_rollout import SimulatorCost

    model = None
    if cfg.cost == "latent":
        if not run:
            raise UsageError(
                "planner.dynamics=sim planner.cost=latent needs run=<run dir>: its encoder "
                "embeds the rendered frames (cost=state or cost=pixels need none)"
            )
        model = _deployed(run, device, image_size)
    return build_planner(cfg, cost=SimulatorCost(cfg.cost, image_size, camera, model, workers))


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
            datas = [_ScenarioData(corpus, m, sc, history) for sc in group]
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
