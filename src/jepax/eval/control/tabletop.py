"""Closed-loop control evaluation in the simulator (paper Section 4 "Deployment", Appendix A).

For every scenario (`jepax.envs.tabletop.scenarios`) the simulator is restored to the segment's
start state, the goal image is the segment's end frame, and an MPC loop plans with the deployed
visual world model: each plan covers `horizon` macro-steps, the first `receding_horizon` of them
(all 5 = 25 environment actions by default) are executed open loop, and planning repeats from
the resulting observation until the scenario's budget of rows is spent. Success is the family's
predicate on the executed physical trajectory, never a latent distance.

Reference rows in the same harness: `planner=random` (uniform random actions) and
`planner=expert`, which replays the source episode's recorded expert actions over the segment
(restore + replay is exact), i.e. what the data's own expert achieved on these scenarios.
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
from jepax.identity import check_evaluable
from jepax.plan.config import PlannerConfig
from jepax.plan.factory import build_planner


class _ScenarioData:
    """What one scenario needs from the corpus: start state, history, goal frame, task goal."""

    def __init__(self, corpus: Path, manifest: dict, sc: Scenario, history: int):
        e = manifest["episodes"][sc.episode]
        first = max(0, sc.start_row - history + 1)
        with h5py.File(corpus / manifest["shards"][e["shard"]]["file"], "r") as h:
            o = e["offset"]
            self.state = h["sim_state"][o + sc.start_row]
            self.frames = list(h["pixels"][o + first : o + sc.start_row + 1])
            self.actions = list(h["action"][o + first : o + sc.start_row])
            self.goal_frame = h["pixels"][o + sc.goal_row]
            self.expert_actions = h["action"][o + sc.start_row : o + sc.goal_row]
            goal = json.loads(h["goal"][e["index"]])
        path = corpus / manifest["shards"][e["shard"]]["file"]
        check_finite(path, "sim_state", self.state[None], o + sc.start_row)
        check_finite(path, "action", np.asarray(self.expert_actions), o + sc.start_row)
        self.task = TaskScenario([], {k: np.asarray(v) for k, v in goal.items()})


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
    """

    seed: int
    goal_frame: np.ndarray
    frames: list[np.ndarray]
    actions: list[np.ndarray]
    budget_rows: int
    execute: Callable[[np.ndarray], np.ndarray]
    plan_times: list[float] = field(default_factory=list)
    done: int = 0


def drive(planner, runs: list[MPCRun], recorded: list, history: int, receding: int) -> None:
    """The controllers of `runs`: planner "expert" replays each run's `recorded` chunks, any
    other planner runs `mpc_batch`. Extends every run's frames in place."""
    if planner == "expert":
        for run, chunks in zip(runs, recorded, strict=True):
            run.frames += [run.execute(chunk) for chunk in chunks]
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
    model's batched matrix products round differently in the last bits (measured in the
    README). Scenarios whose observed history is shorter (a start near an episode's first row)
    are planned in their own group, since a batch shares one history length.
    """
    planner.reset(seed=[r.seed for r in runs])
    generators = list(planner.row_generators)
    while True:
        active = [i for i, r in enumerate(runs) if r.done < r.budget_rows]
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
            t0 = time.perf_counter()
            result = planner.plan(obs, goal, hist)
            dt = (time.perf_counter() - t0) / len(idx)
            plans = result.actions[:, :receding].cpu().numpy()
            for k, i in enumerate(idx):
                r = runs[i]
                r.plan_times.append(dt)
                for chunk in plans[k]:
                    if r.done >= r.budget_rows:
                        break
                    r.frames.append(r.execute(chunk))
                    r.actions.append(chunk.astype(np.float32))
                    r.done += 1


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
) -> dict:
    """Run one scenario; returns its outcome record (and frames when `record`)."""
    return run_scenarios([sc], [data], [env], planner, history, receding, [record])[0]


def run_scenarios(
    scs: list[Scenario],
    datas: list[_ScenarioData],
    envs: list[TabletopEnv],
    planner,
    history: int,
    receding: int,
    record: list[bool],
) -> list[dict]:
    """Run scenarios side by side, scenario i in `envs[i]` (distinct simulators), planned
    together by `mpc_batch`; returns their outcome records in order."""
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
        )
        for sc, data, env in zip(scs, datas, envs, strict=True)
    ]
    # Expert: its own segment exactly; it ends where the goal frame was taken (holding on for
    # the rest of the budget would test creep, not the expert).
    drive(planner, runs, [d.expert_actions for d in datas], history, receding)
    return [
        outcome(
            sc,
            get_config(sc.config).success(env.log.arrays(), data.task, sc.family),
            run.frames,
            len(data.frames),
            run.plan_times,
            rec,
        )
        for sc, data, env, run, rec in zip(scs, datas, envs, runs, record, strict=True)
    ]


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


def make_planner(planner_cfg, run: str | None, device: str, history: int, image_size: int):
    """The MPC planner for a planner config: (planner | "expert", history, receding, settings).

    `planner_cfg` is a `PlannerConfig` or a dict of its fields (as stored in control.json).
    """
    from omegaconf import OmegaConf

    cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(PlannerConfig), planner_cfg))
    settings = OmegaConf.to_container(OmegaConf.structured(cfg))
    if cfg.name == "expert":
        return "expert", 1, 0, settings
    if cfg.name == "random":
        return build_planner(cfg), 1, cfg.receding_horizon, settings
    if not run:
        raise UsageError(f"jepax control planner={cfg.name} needs run=<run dir>")
    model = load_deployed(run, device)
    if image_size != model.cfg.vision.image_size:
        raise UsageError(
            f"the corpus has {image_size} px frames, the model expects "
            f"{model.cfg.vision.image_size} px"
        )
    return (
        build_planner(cfg, model),
        min(history, model.cfg.history),
        cfg.receding_horizon,
        settings,
    )


def evaluate_control(c, log=print) -> dict:
    """Run `jepax control` from its `jepax.eval.control.config.ControlConfig`."""
    corpus = Path(c.data)
    m = open_corpus(corpus)
    scenarios = sample_scenarios(
        corpus,
        c.scenarios.per_family,
        c.scenarios.seed,
        c.scenarios.split,
        list(c.scenarios.families) or None,
    )
    if not scenarios:
        raise UsageError(f"{corpus}: no {c.scenarios.split}-split segment the expert completed")
    device = pick_device(c.device)
    if c.run and c.planner.name not in ("random", "expert"):
        check_evaluable(c.run, c.data, c.allow_partial)
    planner, history, receding, settings = make_planner(
        c.planner, c.run, device, c.history, m["image_size"]
    )
    name = c.planner.name
    protocol = {
        "planner": name,
        "scenarios": {
            "per_family": c.scenarios.per_family,
            "seed": c.scenarios.seed,
            "split": c.scenarios.split,
        },
        "data": str(corpus.resolve()),
        "device": device,
        "history": history,
        "planner_settings": settings,
    }
    if c.run:
        protocol["run"] = str(Path(c.run).resolve())
    batch = 1 if planner == "expert" else c.batch
    protocol["plan_batch"] = batch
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
                    envs[key] = TabletopEnv(get_config(sc.config).asset_names, m["image_size"])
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
    families = sorted({r["family"] for r in records})
    per_family = {
        f: float(np.mean([r["success"] for r in records if r["family"] == f])) for f in families
    }
    plan_s = [t for r in records for t in r["plan_s"]]
    return {
        "success": {"overall": float(np.mean(list(per_family.values()))), **per_family},
        "success_pooled": float(np.mean([r["success"] for r in records])),
        "n_scenarios": len(records),
        "median_plan_s": statistics.median(plan_s) if plan_s else None,
        "scenarios": [{k: v for k, v in r.items() if k != "plan_s"} for r in records],
        "protocol": protocol,
        "wall_s": time.time() - t_start,
    }


def run_control(c, log=print) -> Path:
    out = Path(c.out)
    out.mkdir(parents=True, exist_ok=True)
    result = evaluate_control(c, log)
    path = out / "control.json"
    write_json_atomic(path, result)
    fam = "  ".join(f"{k} {v:.2f}" for k, v in result["success"].items())
    log(f"control ({c.planner.name}): {fam}")
    return path
