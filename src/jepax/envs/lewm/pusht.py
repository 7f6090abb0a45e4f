"""Push-T (`swm/PushT-v1`): push a T-shaped block onto a goal pose with a disc agent.

Privileged state (`jepax.envs.lewm.mappings.PushTMapping`, pixels of the 512 px pymunk window):
slot 0 is the T-block (union-of-two-boxes SDF, half-extents (60, 60, 15), rotation about z by
the block angle, position = bounding-box centre); the effector token is the agent disc
(position, identity rotation, opening 0). The agent's velocity is in the restore vector only,
never in a token.

Success (`PushT.eval_state`, stable_worldmodel/envs/pusht/env.py:347): agent + block position
within 20 px (L2 over the first four state entries) and block angle within pi/9 of the goal.
Collection: LeWM's `WeakPolicy` (random relative targets kept within 100 px of the block), or
uniform random actions.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from jepax.envs.lewm.base import OneEnvBatch, SwmGymEnv
from jepax.envs.lewm.swm import load_swm, require_module


class PushTEnv(SwmGymEnv):
    name = "pusht"
    gym_id = "swm/PushT-v1"
    action_dim = 2
    policies = ("weak", "random")

    def __init__(self, image_size: int = 64, seed: int = 0) -> None:
        super().__init__(image_size, seed)
        for mod in ("pygame", "pymunk", "shapely"):
            require_module(mod, "Push-T")
        load_swm()
        self._make()

    def swm_make_kwargs(self) -> dict:
        # The env renders at `resolution` itself (pygame draws at 512 px, then resizes).
        return {"resolution": self.image_size}

    def swm_frame(self, render: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(render)

    @staticmethod
    def state_of(u) -> np.ndarray:
        return np.asarray(u._get_obs(), np.float64)

    def _state(self) -> np.ndarray:
        return self.state_of(self.u)

    def columns(self) -> dict[str, np.ndarray]:
        return {"state": self._state()}  # agent xy, block xy, block angle, agent vxy

    def restore(self, sim_state: np.ndarray) -> None:
        self.u._set_state(np.asarray(sim_state, np.float64))

    def set_goal(self, sim_state: np.ndarray) -> None:
        self.u._set_goal_state(np.asarray(sim_state, np.float64))

    def success(self) -> bool:
        ok, _ = self.u.eval_state(np.asarray(self.u.goal_state, np.float64), self._state())
        return bool(ok)

    def make_policy(
        self, kind: str, rng: np.random.Generator, noise: float
    ) -> Callable[[], np.ndarray]:
        if kind == "random":
            return lambda: rng.uniform(-1, 1, 2).astype(np.float32)
        if kind != "weak":
            raise ValueError(f"Push-T policies are {self.policies}, got {kind!r}")
        from stable_worldmodel.envs.pusht.expert_policy import WeakPolicy

        policy = WeakPolicy(seed=int(rng.integers(2**31)))
        policy.set_env(OneEnvBatch(self.env))  # it indexes actions per env of a vector env
        return lambda: np.asarray(policy.get_action({}), np.float32).reshape(2)
