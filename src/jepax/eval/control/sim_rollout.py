"""The simulator ceiling rungs of the control ladder (``planner.dynamics=sim``).

The same CEM / z-CEM search, on the same scenarios, with the same samples, iterations, elites,
horizon, receding horizon and action prior as the run it is compared with, but every candidate
plan is scored by executing it in a copy of the scenario's simulator restored to the
scenario's current state (`TabletopEnv.set_state` is exact, so the copy's future is the future
the plan would have): the world model is replaced by the truth. Three terminal costs:

- ``state``: `state_cost`, a weighted distance of the privileged state to the goal row's;
- ``pixels``: squared L2 of the rendered terminal frame to the goal frame (float pixels / 255);
- ``latent``: the run's encoder applied to the rendered terminal frame, squared L2 to the goal
  frame's latent: LeWM's planning cost with perfect dynamics.

If even sim + state cannot solve a protocol's scenarios at a search budget, no world model can;
if sim + latent fails where sim + state succeeds, the encoder's latent geometry is the limit.

Candidates spread over ``workers`` processes (spawned, one thread each); each worker keeps one
environment per configuration and restores it for every candidate, so a candidate's cost does
not depend on the worker count or on the other candidates. Shape letters: B scenarios,
S candidates, T horizon, A chunk (25).
"""

from __future__ import annotations

import multiprocessing as mp
import os
from dataclasses import dataclass

import numpy as np
import torch

from jepax.data.batch import ACTION_DIM, CHUNK

POS_SCALE = 0.03
"""Object position error that costs 1 (m): the suite's typical placement tolerance."""
ROT_SCALE_DEG = 20.0
"""Object orientation error (modulo the asset's symmetry) that costs 1: the default tolerance."""
TCP_SCALE, TCP_WEIGHT = 0.05, 0.1
"""Tool-centre error costing TCP_WEIGHT (m): a weak pull towards where the expert's hand was,
so that pushing and grasping also prefer the right approach."""
OPEN_SCALE, OPEN_WEIGHT = 0.02, 0.1
"""Finger-opening error costing OPEN_WEIGHT (m): a weak pull towards the goal's grip."""


def state_cost(state: dict, goal: dict, symmetries: tuple[str, ...]) -> float:
    """The ``state`` cost of one terminal state.

    J = sum over the scene's objects k of |p_k - g_k|^2 / POS_SCALE^2 + (angle_k / ROT_SCALE)^2
        + TCP_WEIGHT |tcp - g_tcp|^2 / TCP_SCALE^2 + OPEN_WEIGHT (o - g_o)^2 / OPEN_SCALE^2,

    with angle_k the smallest rotation between object k's orientation and its goal one modulo
    the asset's symmetry (degrees). Every object counts, not only the manipulated one: a plan
    that knocks a fixture or a stacking base away is worse.

    Args:
        state: obj_pos (K, 3), obj_rot (K, 3, 3), ee_pos (3,), ee_open (1,) of the scene's K
            objects.
        goal: the goal row's privileged state, same keys (extra slots ignored).
        symmetries: the K assets' symmetry labels.
    """
    from jepax.envs.tabletop.rotations import symmetric_angle_error

    J = 0.0
    for k, sym in enumerate(symmetries):
        J += float(np.sum((state["obj_pos"][k] - goal["obj_pos"][k]) ** 2)) / POS_SCALE**2
        angle = symmetric_angle_error(state["obj_rot"][k], goal["obj_rot"][k], sym)
        J += (angle / ROT_SCALE_DEG) ** 2
    J += TCP_WEIGHT * float(np.sum((state["ee_pos"] - goal["ee_pos"]) ** 2)) / TCP_SCALE**2
    J += OPEN_WEIGHT * float((state["ee_open"][0] - goal["ee_open"][0]) ** 2) / OPEN_SCALE**2
    return J


@dataclass(frozen=True)
class RolloutTask:
    """Candidates of one scenario for one worker.

    Attributes:
        assets: the configuration's asset names (the scene).
        state: (ns,) the scenario's current simulator state.
        actions: (n, T, A) candidate chunks.
        kind: state | pixels | latent (latent and pixels render the terminal frame).
        goal_state: the goal row's privileged state (state cost).
        goal_frame: (S, S, 3) uint8 goal frame (pixels cost).
    """

    assets: tuple[str, ...]
    state: np.ndarray
    actions: np.ndarray
    kind: str
    goal_state: dict
    goal_frame: np.ndarray


class Roller:
    """Executes candidates in restored simulators: one `TabletopEnv` per scene, reused."""

    def __init__(self, image_size: int, camera: str):
        self.image_size, self.camera = image_size, camera
        self.envs: dict = {}

    def env(self, assets: tuple[str, ...]):
        from jepax.envs.tabletop.env import TabletopEnv

        if assets not in self.envs:
            self.envs[assets] = TabletopEnv(assets, self.image_size, camera=self.camera)
        return self.envs[assets]

    def terminal(self, assets, state: np.ndarray, plan: np.ndarray, render: bool):
        """Restore `state`, execute `plan` (T, A) and return (privileged state, frame or None)."""
        env = self.env(tuple(assets))
        env.set_state(state)
        for chunk in plan:
            env.step_chunk(np.asarray(chunk).reshape(CHUNK, ACTION_DIM))
        ps = env.privileged_state()
        k = len(env.assets)
        terminal = {
            "obj_pos": ps["obj_pos"][:k],
            "obj_rot": ps["obj_rot"][:k].reshape(k, 3, 3),
            "ee_pos": ps["ee_pos"],
            "ee_open": ps["ee_open"],
        }
        return terminal, (env.render() if render else None)

    def __call__(self, task: RolloutTask) -> np.ndarray:
        """(n,) costs (state, pixels) or (n, S, S, 3) uint8 terminal frames (latent)."""
        from jepax.envs.tabletop.assets import get_asset

        syms = tuple(get_asset(a).symmetry for a in task.assets)
        out = []
        for plan in task.actions:
            st, frame = self.terminal(task.assets, task.state, plan, task.kind != "state")
            if task.kind == "state":
                out.append(state_cost(st, task.goal_state, syms))
            elif task.kind == "pixels":
                d = frame.astype(np.float32) / 255 - task.goal_frame.astype(np.float32) / 255
                out.append(float(np.square(d).sum()))
            else:
                out.append(frame)
        return np.stack(out) if task.kind == "latent" else np.asarray(out, np.float64)

    def close(self) -> None:
        for env in self.envs.values():
            env.close()
        self.envs.clear()


_WORKER: Roller | None = None


def _init_worker(image_size: int, camera: str) -> None:
    global _WORKER
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ.setdefault("LP_NUM_THREADS", "1")
    torch.set_num_threads(1)
    _WORKER = Roller(image_size, camera)


def _run_task(task: RolloutTask) -> np.ndarray:
    assert _WORKER is not None
    return _WORKER(task)


@dataclass(frozen=True)
class SimContext:
    """One plan's scenarios (bound by the MPC loop) and, for the latent cost, the goal latents
    (B, D)."""

    scenarios: list
    z_goal: torch.Tensor | None

    @property
    def batch_size(self) -> int:
        return len(self.scenarios)

    @property
    def device(self) -> torch.device:
        return torch.device("cpu")


class SimulatorCost:
    """The planning cost of a simulator rung, with `TerminalLatentCost`'s interface
    (``context`` once per plan, then ``cost(ctx, candidates) -> (B, S)``).

    The MPC loop calls ``bind(runs)`` before each plan with the `MPCRun`s being planned: each
    gives its simulator's current state (``sim_state()``) and its goal (``goal``: config,
    frame, state).

    Args:
        kind: state | pixels | latent.
        image_size, camera: how terminal frames are rendered (the corpus's).
        model: the run's world model (its encoder), for ``latent``; in eval mode.
        workers: rollout processes (1: in this process).
    """

    def __init__(self, kind: str, image_size: int, camera: str, model=None, workers: int = 1):
        if kind not in ("state", "pixels", "latent"):
            raise ValueError(f"planner.cost must be state, pixels or latent, got {kind!r}")
        if kind == "latent" and model is None:
            raise ValueError("planner.dynamics=sim with cost=latent needs run=<run> (its encoder)")
        self.kind, self.model, self.workers = kind, model, max(1, int(workers))
        self.image_size, self.camera = image_size, camera
        self._bound: list | None = None
        self._local: Roller | None = None
        self._pool = None

    # ---------------------------------------------------------------- plumbing
    def bind(self, runs: list) -> None:
        """The scenarios of the next plan: their current states and goals, in batch order."""
        from jepax.envs.tabletop.tasks import get_config

        self._bound = [
            {
                "assets": tuple(get_config(r.goal["config"]).asset_names),
                "state": r.sim_state(),
                "goal_state": r.goal["state"],
                "goal_frame": r.goal["frame"],
            }
            for r in runs
        ]

    def _map(self, tasks: list[RolloutTask]) -> list[np.ndarray]:
        if self.workers == 1:
            if self._local is None:
                self._local = Roller(self.image_size, self.camera)
            return [self._local(t) for t in tasks]
        if self._pool is None:
            ctx = mp.get_context("spawn")  # fresh interpreters: no inherited EGL context
            self._pool = ctx.Pool(
                self.workers, initializer=_init_worker, initargs=(self.image_size, self.camera)
            )
        return self._pool.map(_run_task, tasks)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None
        if self._local is not None:
            self._local.close()
            self._local = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    # ---------------------------------------------------------------- the cost interface
    def context(self, obs, goal, action_hist=None, *, encoded: bool = False) -> SimContext:
        """The bound scenarios; ``obs`` and ``goal`` only fix B (the simulator needs no frames),
        except that the latent cost encodes the goal frames once here."""
        if self._bound is None or len(self._bound) != obs.shape[0]:
            raise RuntimeError(
                "the simulator cost has no scenarios bound for this plan: the MPC loop binds "
                "them (jepax.eval.control.mpc.mpc_batch)"
            )
        z_goal = None
        if self.kind == "latent":
            with torch.inference_mode():
                z_goal = self.model.encode(goal[:, None]).float()[:, 0].cpu()
        return SimContext(list(self._bound), z_goal)

    def __call__(self, ctx: SimContext, actions: torch.Tensor) -> torch.Tensor:
        """(B, S, T, A) candidates -> (B, S) float32 costs."""
        B, S = actions.shape[:2]
        if B != ctx.batch_size:
            raise ValueError(f"{B} candidate rows for {ctx.batch_size} bound scenarios")
        plans = actions.detach().cpu().float().numpy()
        per = -(-S // (2 * self.workers)) if self.workers > 1 else S  # ~2 tasks per worker
        tasks, index = [], []
        for b, sc in enumerate(ctx.scenarios):
            for lo in range(0, S, per):
                tasks.append(
                    RolloutTask(
                        sc["assets"],
                        sc["state"],
                        plans[b, lo : lo + per],
                        self.kind,
                        sc["goal_state"],
                        sc["goal_frame"],
                    )
                )
                index.append(b)
        results = self._map(tasks)
        if self.kind != "latent":
            J = np.zeros((B, S))
            fill = [0] * B
            for b, r in zip(index, results, strict=True):
                J[b, fill[b] : fill[b] + len(r)] = r
                fill[b] += len(r)
            return torch.from_numpy(J).float()
        frames = torch.from_numpy(np.concatenate(results)).view(B, S, *results[0].shape[1:])
        with torch.inference_mode():
            z = self.model.encode(frames.reshape(B * S, 1, *frames.shape[2:])).float()
        z = z.view(B, S, -1).cpu()
        return (z - ctx.z_goal[:, None]).square().sum(-1)
