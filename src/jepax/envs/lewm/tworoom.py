"""Two-Room (`swm/TwoRoom-v1`): steer a point agent through a door in a wall to a target.

Privileged state (`jepax.envs.lewm.mappings.TwoRoomMapping`, pixels of the 224 px frame): the
effector token is the agent (position, identity rotation, opening 0). With LeWM's default
variations (`agent.position`, `target.position`: stable_worldmodel/envs/two_room/env.py:17) the
wall and door never move, so the scene has no object slot; the target is goal information and
is never a token.

Success (env.py:273): the agent within 16 px of the target (the env's `terminated`).
Collection: LeWM's `ExpertPolicy` (through the nearest door that fits, then to the target) with
its own Gaussian `action_noise`, or uniform random actions.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from jepax.envs.lewm.base import SwmGymEnv
from jepax.envs.lewm.swm import load_swm

SUCCESS_RADIUS = 16.0
"""px; TwoRoomEnv.step's termination distance (env.py:273)."""


class TwoRoomEnv(SwmGymEnv):
    name = "tworoom"
    gym_id = "swm/TwoRoom-v1"
    action_dim = 2
    policies = ("expert", "random")

    def __init__(self, image_size: int = 64, seed: int = 0) -> None:
        super().__init__(image_size, seed)
        load_swm()
        self._make()  # it renders 224 px frames (TwoRoomEnv.IMG_SIZE); `frame` resizes them

    @staticmethod
    def state_of(u) -> np.ndarray:
        return u.agent_position.detach().cpu().numpy().astype(np.float64)

    def _agent(self) -> np.ndarray:
        return self.state_of(self.u)

    def columns(self) -> dict[str, np.ndarray]:
        return {"pos_agent": self._agent()}

    def restore(self, sim_state: np.ndarray) -> None:
        self.u._set_state(np.asarray(sim_state, np.float32).reshape(2))

    def set_goal(self, sim_state: np.ndarray) -> None:
        self.u._set_goal_state(np.asarray(sim_state, np.float32).reshape(2))

    def success(self) -> bool:
        target = self.u.target_position.detach().cpu().numpy()
        return bool(np.linalg.norm(self._agent() - target) < SUCCESS_RADIUS)

    def next_goal(self, seed: int) -> None:
        # reset draws agent and target positions; keep the agent where it is
        self.env.reset(seed=int(seed), options={"state": self._agent().astype(np.float32)})

    def make_policy(
        self, kind: str, rng: np.random.Generator, noise: float
    ) -> Callable[[], np.ndarray]:
        if kind == "random":
            return lambda: rng.uniform(-1, 1, 2).astype(np.float32)
        if kind != "expert":
            raise ValueError(f"Two-Room policies are {self.policies}, got {kind!r}")
        from stable_worldmodel.envs.two_room.expert_policy import ExpertPolicy

        policy = ExpertPolicy(action_noise=float(noise), seed=int(rng.integers(2**31)))
        policy.set_env(self.env)
        return lambda: np.clip(
            np.asarray(policy.get_action(self.u._get_info()), np.float32).reshape(2), -1, 1
        )
