"""DeepMind Control reacher (`swm/ReacherDMControl-v0`) as a LeWM adapter.

The env is stable-worldmodel 0.1.1's `envs/dmcontrol/reacher.py::ReacherDMControlWrapper` over
dm_control 1.0.x `suite/reacher.py` (a two-link planar arm; action Box(-1, 1, 2) float64 =
shoulder and wrist torques, each repeated for 2 physics steps of 0.02 s,
`dmcontrol.py:38, 113`; dm_control ends its episode after 1000 physics steps = 500 env steps).
LeWM's reacher data is random-policy data; the wrapper's default task ('hard') never
terminates, so this adapter builds the `qpos_match` task (the one LeWM's evaluation configs
restore states and goals with), whose goal is a joint configuration (`set_target_qpos`).
Collection episodes (`reset`) have no goal set, so they never terminate either.

    env = ReacherEnv(image_size=64)
    env.reset(seed=3)
    policy = env.make_policy("random", np.random.default_rng(3), noise=0.0)
    env.step(policy()); env.frame()   # (64, 64, 3) uint8

Columns and privileged tokens (`columns()`, read by `jepax.envs.lewm.mappings.ReacherMapping`, the
mapping that reads LeWM's `reacher_random.h5`; all from the wrapper's `info`,
`dmcontrol.py:52-59`, `reacher.py:130-138`):
    qpos        (2,) shoulder, wrist angles (rad) -> forward kinematics: obj_pos / obj_rot of
                     slots 0, 1 (arm and hand capsules), ee_pos / ee_rot (fingertip)
    qvel        (2,) joint velocities              -> qvel, sim_state = qpos | qvel
    finger_pos  (2,) fingertip geom x, y (m)       -> checked against that kinematics (1 mm)
The target (invisible in the frames: the wrapper's `render_target` variation defaults to 0) is
not a privileged token.

Success (the env's own predicate, `custom_tasks/reacher.py:27-33`
`ReacherQPosMatchTask.get_termination`): every joint angle within 0.05 rad of the target qpos
(strictly; raw angles, so a shoulder angle 2 pi away does not match). `terminated` is that test
after a physics step (`reacher.py:188-194`).

Rendering speed: MuJoCo's shadows and 4x multisampling are switched off in the MJCF
(`visual.quality`): step + 64 px frame goes from ~45-50 to ~240-310 steps/s on a CPU (physics
alone ~10,000).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from jepax.envs.lewm.base import LeWMEnv, render_without_shadows
from jepax.envs.lewm.swm import load_swm, require_module
from jepax.envs.single_task import split_qpos_qvel

COLUMNS = {"qpos": 2, "qvel": 2, "finger_pos": 2}
"""LeWM column name -> width that `columns()` returns."""


class ReacherEnv(LeWMEnv):
    """DMC reacher with the qpos_match task (see the module docstring).

    Args:
        image_size: side S of the rendered frames (rendered at S x S directly).
        seed: seed of the first episode (`reset(seed)` is called at construction).
    """

    name = "reacher"
    gym_id = "swm/ReacherDMControl-v0"
    action_dim = 2
    policies = ("random",)

    def __init__(self, image_size: int = 64, seed: int = 0) -> None:
        super().__init__(image_size=image_size, seed=seed)
        require_module("dm_control", self.name)
        load_swm()
        import gymnasium as gym

        self.env = gym.make(
            self.gym_id, render_mode="rgb_array", disable_env_checker=True, **self.swm_make_kwargs()
        )
        self._u = self.env.unwrapped
        self.swm_prepare(self._u)
        self.reset(self.seed)

    # ------------------------------------------------------------------ swm's World
    swm_keys = ("pixels", "qpos", "qvel")
    action_dtype = np.float64

    def swm_make_kwargs(self) -> dict:
        return {"task": "qpos_match"}

    def swm_prepare(self, u) -> None:
        # the wrapper compiled its MJCF in __init__ and recompiles in reset only when marked
        # dirty (dmcontrol.py:74-76)
        render_without_shadows(u)
        u.mark_dirty()

    def swm_render(self, u) -> np.ndarray:
        return np.asarray(u.render(width=self.image_size, height=self.image_size), np.uint8)

    @staticmethod
    def state_of(u) -> np.ndarray:
        data = u.env.physics.data
        return np.concatenate([data.qpos, data.qvel]).astype(np.float64)

    def swm_callables(self, reset_seed: int, goal_state: np.ndarray) -> list[dict]:
        """The wrapper's own `set_state` and `set_target_qpos` (the ones LeWM's evaluation
        configs restore with) of the start row's ``qpos`` / ``qvel`` and the goal row's
        ``goal_qpos``. No seeded reset is needed: `restore` is itself an unseeded dm_control
        reset followed by `set_state`, which sets the whole physics state (the random target
        it draws is invisible and not part of the qpos_match task); `reset_seed` is unused."""
        return [
            {"method": "set_state", "args": {"qpos": {"value": "qpos"}, "qvel": {"value": "qvel"}}},
            {"method": "set_target_qpos", "args": {"target_qpos": {"value": "goal_qpos"}}},
        ]

    @property
    def _physics(self):
        return self._u.env.physics

    # ------------------------------------------------------------------ collection
    def reset(self, seed: int) -> None:
        """New episode: random joint angles (and invisible target) drawn from `seed`; no goal."""
        self.env.reset(seed=int(seed))
        self._u.env.task.target_qpos = None  # the task's "no goal" state: never terminates

    def step(self, action: np.ndarray) -> bool:
        """One env step (2 physics steps) of action (2,) in [-1, 1]."""
        if self._dm_episode_over():
            # dm_control resets itself (new random state) on the step after its episode ended
            # (success or its 20 s time limit, `rl/control.py` Environment.step): continue the
            # current state in a fresh dm_control episode instead
            self.restore(self.sim_state())
        action = np.asarray(action, self.action_dtype).reshape(self.action_dim)
        _, _, terminated, _, _ = self.env.step(action)
        return bool(terminated)

    def _dm_episode_over(self) -> bool:
        return bool(getattr(self._u.env, "_reset_next_step", False))

    def frame(self) -> np.ndarray:
        """(S, S, 3) uint8 RGB from camera 0 (the wrapper's; `render()` defaults to 224 px)."""
        return self.swm_render(self._u)

    # ------------------------------------------------------------------ state
    def columns(self) -> dict[str, np.ndarray]:
        """LeWM's columns of the current state (module docstring), 1-D float64 arrays."""
        info = self._u.info
        return {k: np.asarray(info[k], np.float64).reshape(-1) for k in COLUMNS}

    def sim_state(self) -> np.ndarray:
        """(4,) float64: qpos | qvel."""
        return self.state_of(self._u)

    def restore(self, sim_state: np.ndarray) -> None:
        """Set qpos | qvel (4,) through the wrapper's reset `state` option (a fresh dm_control
        episode, so its time limit restarts); the goal (target qpos) is kept."""
        model = self._physics.model
        qpos, qvel = split_qpos_qvel(sim_state, model.nq, model.nv, "reacher")
        self.env.reset(options={"state": np.concatenate([qpos, qvel])})

    def set_goal(self, sim_state: np.ndarray) -> None:
        """Target configuration = the qpos (first 2 entries) of `sim_state` (4,)."""
        s = np.asarray(sim_state, np.float64).reshape(-1)
        self._u.set_target_qpos(s[: self._physics.model.nq])

    def success(self) -> bool:
        """The qpos_match task's termination test for the current state."""
        return self._u.env.task.get_termination(self._physics) is not None

    # ------------------------------------------------------------------ policies
    def make_policy(
        self, kind: str, rng: np.random.Generator, noise: float
    ) -> Callable[[], np.ndarray]:
        """`random`: uniform in [-1, 1]^2, float64 (LeWM's reacher data is random; its expert
        needs a checkpoint from a hub). `noise` is ignored."""
        if kind != "random":
            raise ValueError(f"reacher policies are {self.policies}, got {kind!r}")
        return lambda: rng.uniform(-1.0, 1.0, self.action_dim)
