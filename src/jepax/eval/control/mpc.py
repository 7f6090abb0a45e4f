"""The MPC machinery every control harness shares (the tabletop's, `jepax.eval.control.tabletop`;
LeWM's single-task one, `jepax.eval.control.single_task`): what a scenario reads from its corpus
(`ScenarioRows`), one scenario's controller (`MPCRun`), the batched receding-horizon loop
(`mpc_batch`) and the expert replay (`drive`), a scenario's outcome record and video, and the
planner a `PlannerConfig` builds (`make_planner`: the world model, the simulator rungs, random,
expert).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
import torch

from jepax.atomic import atomic_path
from jepax.envs.scenarios import Scenario
from jepax.errors import UsageError
from jepax.eval.probes.encode import load_deployed
from jepax.plan.config import PlannerConfig
from jepax.plan.factory import build_planner


class ScenarioRows:
    """What one scenario reads from its corpus episode.

    Attributes:
        state: the simulator state (``sim_state``) at the start row.
        frames: the observed (S, S, 3) uint8 frames up to the start row (``history`` at most).
        actions: the (A,) chunks taken between them.
        goal_frame: (S, S, 3) uint8 frame of the goal row.
        goal_state: the goal row's privileged state (here its ``sim_state``; a harness reads
            what its success test and costs need, `read_goal`).
        recorded: (R, A) the episode's recorded chunks from the start row over the budget, as
            far as the episode goes (the last row of an episode has no action): the expert
            replay.
    """

    def __init__(self, corpus: Path, manifest: dict, sc: Scenario, history: int):
        e = manifest["episodes"][sc.episode]
        first = max(0, sc.start_row - history + 1)
        last = min(sc.start_row + sc.budget_rows, e["length"] - 1)
        self.path = corpus / manifest["shards"][e["shard"]]["file"]
        with h5py.File(self.path, "r") as h:
            o = e["offset"]
            self.state = h["sim_state"][o + sc.start_row]
            self.frames = list(h["pixels"][o + first : o + sc.start_row + 1])
            self.actions = list(h["action"][o + first : o + sc.start_row])
            self.goal_frame = h["pixels"][o + sc.goal_row]
            self.recorded = h["action"][o + sc.start_row : o + last]
            self.read_goal(h, e, sc)

    def read_goal(self, h: h5py.File, episode: dict, sc: Scenario) -> None:
        """Read the goal's privileged state from the open shard ``h`` (``episode``: the
        manifest's entry)."""
        self.goal_state = h["sim_state"][episode["offset"] + sc.goal_row]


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


def executes_clipped(planner) -> bool:
    """Whether a harness clips `planner`'s actions to [-1, 1] before executing them: all but a
    planner whose search is unclipped (``search.clip=false``, stable-worldmodel's `CEMSolver`
    convention, whose `World` executes the solver's mean as it is)."""
    search = getattr(getattr(planner, "cfg", None), "search", None)
    return getattr(search, "clip", True)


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
