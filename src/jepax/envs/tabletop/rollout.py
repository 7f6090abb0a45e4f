"""Run one expert episode and record it at the model's row rate (one row = CHUNK env steps).

Row r holds the frame and state *before* the chunk of actions applied at row r, and the chunk
leads to row r + 1; the last row of an episode has no chunk (its action is zero padding and is
never used as a source). Success of each subtask is decided by its predicate on the executed
per-step trajectory truncated where that subtask's segment ends.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jepax.data.batch import ACTION_DIM, CHUNK
from jepax.data.noise import ExpertNoise, NoiseLevel
from jepax.envs.tabletop.env import TabletopEnv
from jepax.envs.tabletop.tasks.base import FAMILIES, Scenario, TaskConfig


@dataclass
class Episode:
    """One recorded episode (R rows, K = NUM_SLOTS, S = image size).

    Attributes:
        pixels: uint8 (R, S, S, 3) or None when not rendered.
        action: float32 (R, CHUNK, ACTION_DIM), zeros on the last row.
        obj_pos, obj_rot: float32 (R, K, 3), (R, K, 9).
        ee_rot, ee_pos, ee_open: float32 (R, 9), (R, 3), (R, 1).
        slot_mask: bool (K,).
        qpos, qvel, sim_state: float64 (R, nq), (R, nv), (R, ns).
        subtask: int8 (R,) index into FAMILIES of the segment that starts at each row.
        subtask_success: family name -> predicate outcome.
        success: all subtasks succeeded.
        steps: environment steps executed.
    """

    pixels: np.ndarray | None
    action: np.ndarray
    obj_pos: np.ndarray
    obj_rot: np.ndarray
    ee_rot: np.ndarray
    ee_pos: np.ndarray
    ee_open: np.ndarray
    slot_mask: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    sim_state: np.ndarray
    subtask: np.ndarray
    subtask_success: dict[str, bool]
    success: bool
    steps: int

    @property
    def rows(self) -> int:
        return len(self.action)


def segment_ends(subtask_rows: np.ndarray) -> dict[int, int]:
    """Family index -> the row where its (last) segment ends (exclusive)."""
    ends: dict[int, int] = {}
    for r, s in enumerate(subtask_rows):
        ends[int(s)] = r + 1
    return ends


def evaluate_subtasks(
    cfg: TaskConfig, scenario: Scenario, traj: dict, subtask_rows: np.ndarray
) -> dict[str, bool]:
    """Predicate outcome of every subtask, each on the trajectory up to its segment's end."""
    out = {}
    ends = segment_ends(subtask_rows)
    n_steps = len(traj["tcp"])
    for fam in cfg.subtasks:
        f = FAMILIES.index(fam)
        if f not in ends:
            out[fam] = False
            continue
        stop = min(ends[f] * CHUNK + 1, n_steps) if ends[f] < len(subtask_rows) else n_steps
        out[fam] = bool(cfg.success({k: v[:stop] for k, v in traj.items()}, scenario, fam))
    return out


def run_episode(
    cfg: TaskConfig,
    env: TabletopEnv,
    scenario: Scenario,
    noise_level: NoiseLevel,
    rng: np.random.Generator,
    render: bool = True,
) -> Episode:
    """Reset `env` to `scenario` and run the (noisy) expert until it finishes or times out."""
    env.set_placements(scenario.placements)
    expert = cfg.make_expert(scenario, ExpertNoise(noise_level, rng))
    rows: dict[str, list] = {
        k: [] for k in ("pixels", "action", "state", "qpos", "qvel", "sim", "subtask")
    }
    while True:
        rows["state"].append(env.privileged_state())
        rows["qpos"].append(env.qpos)
        rows["qvel"].append(env.qvel)
        rows["sim"].append(env.get_state())
        if render:
            rows["pixels"].append(env.render())
        steps = len(env.log.tcp) - 1
        finished = steps + CHUNK > cfg.max_steps
        chunk = np.zeros((CHUNK, ACTION_DIM), np.float32)
        if not finished:
            a = expert.act(env)
            finished = expert.done
        rows["subtask"].append(FAMILIES.index(expert.label))
        if finished:
            rows["action"].append(chunk)
            break
        for i in range(CHUNK):
            if i:
                a = expert.act(env)
            chunk[i] = a
            env.step(a)
        rows["action"].append(chunk)
    traj = env.log.arrays()
    subtask = np.asarray(rows["subtask"], np.int8)
    sub_ok = evaluate_subtasks(cfg, scenario, traj, subtask)
    st = rows["state"]
    return Episode(
        pixels=np.stack(rows["pixels"]) if render else None,
        action=np.stack(rows["action"]).astype(np.float32),
        obj_pos=np.stack([s["obj_pos"] for s in st]),
        obj_rot=np.stack([s["obj_rot"] for s in st]),
        ee_rot=np.stack([s["ee_rot"] for s in st]),
        ee_pos=np.stack([s["ee_pos"] for s in st]),
        ee_open=np.stack([s["ee_open"] for s in st]),
        slot_mask=st[0]["slot_mask"],
        qpos=np.stack(rows["qpos"]),
        qvel=np.stack(rows["qvel"]),
        sim_state=np.stack(rows["sim"]),
        subtask=subtask,
        subtask_success=sub_ok,
        success=all(sub_ok.values()),
        steps=len(traj["tcp"]) - 1,
    )
