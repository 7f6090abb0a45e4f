"""OGBench single-cube pick-and-place (`swm/OGBCube-v0`, env_type='single') as a LeWM adapter.

The env is stable-worldmodel 0.1.1's `envs/ogbench/cube_env.py::CubeEnv` (an ogbench 1.2.2
`ManipSpaceEnv`: UR5e arm + Robotiq 2F-85 gripper, 5-D relative action dxyz, dyaw, dgripper in
Box(-1, 1, 5)), built in LeWM's collection mode: `mode='data_collection'` (each reset draws a
random cube pose and a random target for it; the only mode in which stable-worldmodel's
`ExpertPolicy` works) with `terminate_at_goal=True` and `ob_type='states'` (the 28-d state
observation LeWM's files store; frames come from `render()`, camera 'front_pixels').

    env = CubeEnv(image_size=64)
    env.reset(seed=3)
    policy = env.make_policy("expert", np.random.default_rng(3), noise=0.1)
    while not env.step(policy()): ...

Columns and privileged tokens (`columns()`, read by `jepax.envs.lewm.mappings.CubeMapping`, the
mapping that reads LeWM's `cube_single_expert.h5`); all from ogbench's `compute_ob_info`
(`manipspace_env.py:424`) and CubeEnv's `add_object_info` (`cube_env.py:1437`):
    privileged/block_0_pos   (3,) cube centre (m)          -> obj_pos[:, 0]
    privileged/block_0_quat  (4,) cube orientation, wxyz    -> obj_rot[:, 0] (3x3, row-major)
    proprio/effector_pos     (3,) pinch-site position (m)  -> ee_pos
    proprio/effector_yaw     (1,) gripper yaw (rad)         -> ee_rot = Rz(yaw)
    proprio/gripper_opening  (1,) in [0, 1]                 -> ee_open
    qpos (21,), qvel (20,)   full simulator state           -> qpos, qvel, sim_state = qpos | qvel
Slot 0 is the cube (box SDF, half-extents 0.02 m); the other slots are empty.

Success (the env's own predicate, `cube_env.py:1318-1344` `_compute_successes`, used by
`post_step` at `cube_env.py:1378-1380` in data-collection mode): the target cube (block 0) lies
within 0.04 m (Euclidean, 3-D) of its target, the position of the mocap body
`object_target_0`. `terminated` is that flag after the step (`terminate_at_goal`,
`manipspace_env.py:496-498`, success_timing 'post'). `set_goal` moves the target to the cube
position (and orientation) of a state. The frames show the target as a translucent cube
(`visualize_info=True`, the env's default, as in LeWM's collection), so they carry the goal.

After a step, the derived quantities (effector_pos / effector_yaw, and the frame) are MuJoCo's
kinematics from before the last 2 ms physics substep (`mj_step` computes them before it
integrates), exactly as in LeWM's files; after `restore` they are recomputed from qpos, so they
can differ from the recorded ones by one substep of motion (< 1 mm measured).

Rendering speed: MuJoCo's shadows and 4x multisampling are switched off in the MJCF
(`visual.quality`), which takes step + 64 px frame from ~5 to ~40-50 steps/s on a CPU (physics
alone ~700-800); the frames lose shadows and anti-aliasing (LeWM's released frames have both).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from jepax.envs.lewm.base import LeWMEnv, OneEnvBatch, render_without_shadows
from jepax.envs.lewm.swm import load_swm, require_module
from jepax.envs.single_task import split_qpos_qvel

COLUMNS = {
    "privileged/block_0_pos": 3,
    "privileged/block_0_quat": 4,
    "proprio/effector_pos": 3,
    "proprio/effector_yaw": 1,
    "proprio/gripper_opening": 1,
    "qpos": None,
    "qvel": None,
}
"""LeWM column name -> width (None: the simulator's nq / nv) that `columns()` returns."""
CUBE_JOINT = "object_joint_0"
"""The cube's free joint: qpos[adr:adr + 3] position, qpos[adr + 3:adr + 7] wxyz quaternion."""


class CubeEnv(LeWMEnv):
    """OGBench single cube in LeWM's data-collection mode (see the module docstring).

    Args:
        image_size: side S of the rendered frames (the env renders at S x S directly).
        seed: seed of the first episode (`reset(seed)` is called at construction).
    """

    name = "cube"
    gym_id = "swm/OGBCube-v0"
    action_dim = 5
    policies = ("expert", "random")

    def __init__(self, image_size: int = 64, seed: int = 0) -> None:
        super().__init__(image_size=image_size, seed=seed)
        require_module("ogbench", self.name)
        self._swm = load_swm()
        import gymnasium as gym

        self.env = gym.make(
            self.gym_id, render_mode="rgb_array", disable_env_checker=True, **self.swm_make_kwargs()
        )
        self._u = self.env.unwrapped
        self.swm_prepare(self._u)
        self._episode = 0  # counts resets: an expert restarts its oracle on a new episode
        self.reset(self.seed)

    # ------------------------------------------------------------------ swm's World
    swm_keys = ("pixels", "qpos", "qvel")
    action_dtype = np.float64

    def swm_make_kwargs(self) -> dict:
        return {
            "env_type": "single",
            "ob_type": "states",
            "mode": "data_collection",
            "terminate_at_goal": True,
            "height": self.image_size,
            "width": self.image_size,
        }

    def swm_prepare(self, u) -> None:
        # CubeEnv recompiles its MJCF on every reset (its arm-colour check at cube_env.py:985
        # is inverted), each time through modify_mjcf_model
        render_without_shadows(u)

    def swm_render(self, u) -> np.ndarray:
        return np.asarray(u.render(), np.uint8)

    def swm_close(self, u) -> None:
        # close the EGL renderer now: left to the garbage collector at interpreter exit, its
        # context is freed after EGL and raises
        renderer = getattr(u, "_renderer", None)
        if renderer is not None:
            renderer.close()
            u._renderer = None

    @staticmethod
    def state_of(u) -> np.ndarray:
        return np.concatenate([u.data.qpos, u.data.qvel]).astype(np.float64)

    def swm_callables(self, reset_seed: int, goal_state: np.ndarray) -> list[dict]:
        """`restore` and `set_goal` as the env's own methods: `set_state` of the start row's
        ``qpos`` / ``qvel`` with the `pre_step` / `post_step` CubeEnv's reset `state` option
        runs, then `set_target_pos` of block 0 to the goal's cube pose and `post_step` (the
        success flag for that target). The dataset has no column of the cube's pose alone, so
        the target is handed over as a constant, read from `goal_state` (41,) as `set_goal`
        reads it. No seeded reset is needed: every reset compiles a fresh MjData (so the
        solver's warm start is zero either way), `set_state` sets the whole qpos | qvel, and
        the variations a reset draws (start and goal poses, arm yaw) are all overwritten;
        `reset_seed` is unused. (`restore`'s contact forces are the expert's only: no step
        reads them.)"""
        pos, quat = self._cube_pose(goal_state)

        def const(v) -> dict:
            return {"value": v, "in_dataset": False}

        return [
            {"method": "set_state", "args": {"qpos": {"value": "qpos"}, "qvel": {"value": "qvel"}}},
            {"method": "pre_step"},
            {"method": "post_step"},
            {
                "method": "set_target_pos",
                "args": {"cube_id": const(0), "target_pos": const(pos), "target_quat": const(quat)},
            },
            {"method": "post_step"},
        ]

    # ------------------------------------------------------------------ collection
    def reset(self, seed: int) -> None:
        """New episode: random cube position and yaw, random target, gripper yaw (from `seed`).

        CubeEnv.reset neither passes `seed` on to gymnasium nor seeds its variation space (it
        reseeds it from entropy, `cube_env.py:815-822`), so both streams are seeded here: the
        variations it samples by default (cube start / goal position and yaw) are drawn from a
        space seeded with `seed` and handed over through its `variation_values` reset option.
        """
        from gymnasium.utils import seeding
        from stable_worldmodel.envs.ogbench.cube_env import DEFAULT_VARIATIONS

        seed = int(seed)
        space = self._u.variation_space
        self._swm.spaces.reset_variation_space(
            space, seed=seed, default_variations=DEFAULT_VARIATIONS
        )
        values = {
            k: np.copy(self._swm.utils.get_in(space, k.split(".")).value)
            for k in DEFAULT_VARIATIONS
        }
        self._u.np_random = seeding.np_random(seed)[0]  # arm yaw, target block
        self.env.reset(seed=seed, options={"variation_values": values})
        self._episode += 1

    def step(self, action: np.ndarray) -> bool:
        """One control step (0.05 s, 25 physics steps) of action (5,) in [-1, 1]."""
        action = np.asarray(action, self.action_dtype).reshape(self.action_dim)
        _, _, terminated, _, _ = self.env.step(action)
        return bool(terminated)

    def frame(self) -> np.ndarray:
        """(S, S, 3) uint8 RGB from the 'front_pixels' camera (CubeEnv.render's default)."""
        return self.swm_render(self._u)

    def next_goal(self, seed: int) -> None:
        """A new random target for the cube (the data-collection mode's `set_new_target`); the
        expert's oracle restarts for it."""
        self._u.np_random = np.random.default_rng(int(seed))
        self._u.set_new_target(return_info=False)
        self._episode += 1

    # ------------------------------------------------------------------ state
    def columns(self) -> dict[str, np.ndarray]:
        """LeWM's columns of the current state (module docstring), 1-D float64 arrays."""
        info = self._u.compute_ob_info()
        return {k: np.asarray(info[k], np.float64).reshape(-1) for k in COLUMNS}

    def sim_state(self) -> np.ndarray:
        """(nq + nv,) = (41,) float64: qpos | qvel."""
        return self.state_of(self._u)

    def _split(self, sim_state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return split_qpos_qvel(sim_state, self._u.model.nq, self._u.model.nv, "cube")

    def restore(self, sim_state: np.ndarray) -> None:
        """Set qpos | qvel (41,), as CubeEnv.reset's `state` option does (`cube_env.py:824-840`:
        set_state, pre_step, post_step); the target is kept."""
        import mujoco

        qpos, qvel = self._split(sim_state)
        self._u.set_state(qpos, qvel)
        # contact forces (the expert's gripper_contact) are only computed after a step
        mujoco.mj_rnePostConstraint(self._u.model, self._u.data)
        self._u.pre_step()
        self._u.post_step()

    def set_goal(self, sim_state: np.ndarray) -> None:
        """Move block 0's target to the cube pose of `sim_state` (41,)."""
        import mujoco

        if self._u._target_block != 0:
            raise RuntimeError(f"single-cube env targets block {self._u._target_block}, not 0")
        self._u.set_target_pos(0, *self._cube_pose(sim_state))
        mujoco.mj_kinematics(self._u.model, self._u.data)  # the target marker's pose, for frames
        self._u.post_step()  # the env's success flag for the new target

    def _cube_pose(self, sim_state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Block 0's position (3,) and wxyz quaternion (4,) in `sim_state` (41,)."""
        qpos, _ = self._split(sim_state)
        model = self._u.model
        adr = int(model.jnt_qposadr[model.joint(CUBE_JOINT).id])
        return qpos[adr : adr + 3].copy(), qpos[adr + 3 : adr + 7].copy()

    def success(self) -> bool:
        """CubeEnv's data-collection success: block 0 within 0.04 m of its target."""
        return bool(self._u._compute_successes()[self._u._target_block])

    # ------------------------------------------------------------------ policies
    def make_policy(
        self, kind: str, rng: np.random.Generator, noise: float
    ) -> Callable[[], np.ndarray]:
        """`expert`: stable-worldmodel's ogbench ExpertPolicy ('markov_oracle', its own noise
        off) plus N(0, noise^2) on every action dimension, clipped to [-1, 1]. (LeWM's collector
        default instead draws xi ~ U(0, 0.1) per episode with std (xi, xi, xi, 3 xi, 10 xi).)
        `random`: uniform in [-1, 1]^5. Actions are float32 (5,).

        The oracle reads the current info (`compute_ob_info`, with the target in data-collection
        mode); it restarts on the first call and after each `reset`. When it is done (or after
        its 200-step cap) the ExpertPolicy sets a new target (`expert_policy.py:262-270`), as in
        LeWM's collection; its final arm pose draws from numpy's global RNG (`cube_markov.py`).
        """
        if kind == "random":
            return lambda: rng.uniform(-1.0, 1.0, self.action_dim).astype(np.float32)
        if kind != "expert":
            raise ValueError(f"cube policies are {self.policies}, got {kind!r}")
        from stable_worldmodel.envs.ogbench.expert_policy import ExpertPolicy

        expert = ExpertPolicy(
            policy_type="markov_oracle", action_noise=0.0, seed=int(rng.integers(2**31))
        )
        expert.set_env(OneEnvBatch(self.env))
        episode = [None]  # the episode the oracle was last reset in

        def act() -> np.ndarray:
            info = self._u.compute_ob_info()
            info["step_idx"] = 0 if episode[0] != self._episode else 1  # 0 resets the oracle
            episode[0] = self._episode
            a = expert.get_action({k: [[v]] for k, v in info.items()})[0]
            a = a + rng.normal(0.0, noise, self.action_dim)
            return np.clip(a, -1.0, 1.0).astype(np.float32)

        return act

    def close(self) -> None:
        self.swm_close(self._u)
        super().close()
