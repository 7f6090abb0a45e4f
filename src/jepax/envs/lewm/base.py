"""LeWM's single-task environments on top of the generic surface, and the stable-worldmodel
helpers their adapters share.

An adapter (`LeWMEnv`, a `jepax.envs.single_task.SingleTaskEnv`) wraps one stable-worldmodel
0.1.1 env (`jepax.envs.lewm.swm`) behind that surface: reset / step / frame for collection,
`columns` (the env's state in the column names of LeWM's datasets), `sim_state` / `restore` /
`set_goal` / `success` for planning from dataset rows. What it adds is its privileged mapping:
the tokens of a live state are computed by *the same* column mapping that reads LeWM's
released files (`jepax.envs.lewm.mappings.MAPPINGS`, keyed by the env's `name`), through
`ArraySource`, so a collected corpus and an imported one cannot disagree.

Helpers: `SwmGymEnv` (a gymnasium env stepped directly), `render_without_shadows` (ogbench /
dm_control MJCF), `OneEnvBatch` (one env seen as the vector env stable-worldmodel's policies
index into), `resize_frames`, `ArraySource` and `privileged_episode` (the mapping of an env
name).

Shapes: S image side, A native action dim (2 or 5), R rows of an episode.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path
from typing import ClassVar

import numpy as np

from jepax.envs.lewm.mappings import MAPPINGS, LeWMImportError
from jepax.envs.single_task import SingleTaskEnv
from jepax.errors import UsageError


class SwmHarnessed(ABC):
    """What stable-worldmodel's own `World` needs to run an adapter's env as the adapter runs
    it (`jepax control harness=swm`, `jepax.eval.control.swm_harness`); every LeWM adapter has
    it. The `World` makes its own env with `gym.make(gym_id, **swm_make_kwargs())`, reads the
    dataset columns `swm_keys`, resets the env unseeded, then applies `swm_callables` to the
    unwrapped env: after them its state is the one the adapter's `reset`, `restore` and
    `set_goal` give (tested per env, `tests/eval/control/test_swm_harness.py`).
    """

    swm_keys: ClassVar[tuple[str, ...]] = ("pixels", "sim_state")
    """The per-row corpus columns swm's `HDF5Dataset` loads (the callables name them)."""
    action_dtype: ClassVar[type] = np.float32
    """The dtype `step` hands actions to the env in, and so the `World`'s env gets them in
    (swm's solver hands float32; the values are the same, but an env computes in its input's
    precision: Cube's controller in float32 moves the arm ~1e-7 m from its float64 move)."""

    def swm_make_kwargs(self) -> dict:
        """Keyword arguments of `gym.make(gym_id, ...)` besides the render mode."""
        return {}

    def swm_prepare(self, u) -> None:
        """Make the unwrapped env `u` that swm's `World` built render as this adapter's does
        (called once, before the `World` first resets it). Nothing by default."""
        return None

    def swm_close(self, u) -> None:
        """Free what the unwrapped env `u` holds that its own `close` leaves to the garbage
        collector (called before it is closed). Nothing by default."""
        return None

    @abstractmethod
    def swm_render(self, u) -> np.ndarray:
        """(S, S, 3) uint8: the frame `frame()` would return for the state of the unwrapped
        env `u` (this adapter's, or one that swm's `World` made)."""

    @staticmethod
    @abstractmethod
    def state_of(u) -> np.ndarray:
        """The `sim_state` of an unwrapped env `u` of `gym_id` (this adapter's, or one that
        swm's `World` made)."""

    @abstractmethod
    def swm_callables(self, reset_seed: int, goal_state: np.ndarray) -> list[dict]:
        """`World.evaluate(callables=...)`: the env methods, and their arguments (dataset
        columns of the start row, ``goal_<column>`` of the goal row, or constants), that put
        an env `World` has reset where `reset(reset_seed)`, `restore(start)` and
        `set_goal(goal_state)` put this adapter's."""


class LeWMEnv(SingleTaskEnv, SwmHarnessed):
    """One LeWM single-task environment: `SingleTaskEnv` whose `columns()` are LeWM's dataset
    columns and whose privileged state is LeWM's mapping of them (`MAPPINGS[name]`).

    Args:
        image_size: side S of the frames `frame()` returns (64 on CPU, 224 in LeWM's configs).
        seed: seed of the env's own RNG streams (layouts come from `reset(seed)`).
    """

    name: ClassVar[str]
    """The suite name: pusht | tworoom | cube | reacher, the keys of
    `jepax.envs.lewm.mappings.MAPPINGS`."""
    gym_id: ClassVar[str]
    """The stable-worldmodel gymnasium id."""

    @abstractmethod
    def columns(self) -> dict[str, np.ndarray]:
        """The current state as LeWM dataset columns (1-D arrays), named as in LeWM's files,
        exactly what `MAPPINGS[self.name]` reads (e.g. Push-T `state` (7,))."""

    @classmethod
    def privileged_episode(cls, rows: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        """The unified interface of R recorded states (`columns()` each), mapped by the column
        mapping of the env's released datasets (the module function `privileged_episode`)."""
        if cls.name not in MAPPINGS:
            raise UsageError(
                f"{cls.__name__}: LeWM has no column mapping named {cls.name!r} (mappings: "
                f"{', '.join(MAPPINGS)}); a new environment subclasses "
                "jepax.envs.single_task.SingleTaskEnv"
            )
        return privileged_episode(cls.name, rows)

    def close(self) -> None:
        env = getattr(self, "env", None)
        if env is not None:
            env.close()


class SwmGymEnv(LeWMEnv):
    """An adapter whose env is one stable-worldmodel gymnasium env stepped directly (Push-T,
    Two-Room): `self.env` (the gymnasium env, for its policies) and `self.u` (unwrapped).
    Its restore and goal are the env's own `_set_state` / `_set_goal_state` of a `sim_state`
    row, which swm's callables call as they are."""

    def swm_callables(self, reset_seed: int, goal_state: np.ndarray) -> list[dict]:
        """The seeded reset matters: Push-T's `_set_state` takes one physics step, whose result
        depends on the bodies' previous positions (an unseeded reset, as `World.evaluate` does
        first, would make the restored state itself random). `goal_state` is the dataset's
        ``goal_sim_state``."""
        return [
            {"method": "reset", "args": {"seed": {"value": int(reset_seed), "in_dataset": False}}},
            {"method": "_set_state", "args": {"state": {"value": "sim_state"}}},
            {"method": "_set_goal_state", "args": {"goal_state": {"value": "goal_sim_state"}}},
        ]

    def swm_frame(self, render: np.ndarray) -> np.ndarray:
        """(S, S, 3) uint8: the frame `frame()` returns, from the env's `render()`."""
        return resize_frames(np.ascontiguousarray(render)[None], self.image_size)[0]

    def swm_render(self, u) -> np.ndarray:
        return self.swm_frame(u.render())

    def frame(self) -> np.ndarray:
        return self.swm_render(self.u)

    def sim_state(self) -> np.ndarray:
        return self.state_of(self.u)

    def _make(self, **kwargs) -> None:
        """Build `gym_id` (rgb_array rendering, no env checker) and reset it to `self.seed`."""
        import gymnasium as gym

        self.env = gym.make(
            self.gym_id,
            render_mode="rgb_array",
            disable_env_checker=True,
            **self.swm_make_kwargs(),
            **kwargs,
        )
        self.u = self.env.unwrapped
        self.env.reset(seed=self.seed)

    def reset(self, seed: int) -> None:
        self.env.reset(seed=int(seed))

    def step(self, action: np.ndarray) -> bool:
        _, _, terminated, _, _ = self.u.step(np.asarray(action, self.action_dtype))
        return bool(terminated)


def render_without_shadows(env) -> None:
    """Compile `env`'s MJCF with `visual.quality` shadowsize=0 and offsamples=0 from now on.

    Both ogbench's `CustomMuJoCoEnv` (Cube) and stable-worldmodel's `DMControlWrapper` (Reacher)
    pass their MJCF through `env.modify_mjcf_model` before every compilation, so the setting is
    applied there. ~8x faster software rendering; frames lose shadows and anti-aliasing.
    """
    modify = env.modify_mjcf_model

    def modify_without_shadows(mjcf_model):
        mjcf_model = modify(mjcf_model)
        mjcf_model.visual.quality.shadowsize = 0
        mjcf_model.visual.quality.offsamples = 0
        return mjcf_model

    env.modify_mjcf_model = modify_without_shadows


class OneEnvBatch:
    """One env seen as the vector env stable-worldmodel's policies index into (`envs`,
    `num_envs`, `spec`, and an `action_space` of shape (1, A)): its WeakPolicy (Push-T) and
    ExpertPolicy (Cube) write `actions[i]` per sub-env."""

    def __init__(self, env) -> None:
        from gymnasium import spaces

        self.envs = [env]
        self.num_envs = 1
        self.spec = env.spec
        box = env.action_space
        self.action_space = spaces.Box(box.low[None], box.high[None], dtype=np.float32)


def resize_frames(frames: np.ndarray, size: int) -> np.ndarray:
    """(R, H, W, 3) uint8 -> (R, size, size, 3), area interpolation."""
    if frames.shape[1:3] == (size, size):
        return frames
    try:
        import cv2

        return np.stack(
            [cv2.resize(fr, (size, size), interpolation=cv2.INTER_AREA) for fr in frames]
        )
    except ImportError:  # pragma: no cover - Pillow fallback
        from PIL import Image

        return np.stack(
            [np.asarray(Image.fromarray(fr).resize((size, size), Image.BOX)) for fr in frames]
        )


class ArraySource:
    """A live env's `mappings.ColumnSource` (a file's is `jepax.collect.lewm_import.Source`): one
    episode's columns, for `MAPPINGS`.

    Args:
        columns: name -> (R, ...) array; names as in LeWM's files.
        name: what error messages call the source.
    """

    def __init__(self, columns: dict[str, np.ndarray], name: str = "<live env>") -> None:
        self.path = Path(name)
        self.cols = {k: np.asarray(v) for k, v in columns.items()}
        lens = {len(v) for v in self.cols.values()}
        if len(lens) != 1:
            raise LeWMImportError(f"{name}: columns of different lengths {sorted(lens)}")
        self.rows = lens.pop()
        self.lens = np.array([self.rows], np.int64)
        self.offs = np.array([0], np.int64)

    def find(self, name: str) -> str | None:
        for key in (name, name.replace("/", "_")):
            if key in self.cols:
                return key
        return None

    @staticmethod
    def _width(a: np.ndarray) -> int:
        return 1 if a.ndim == 1 else int(np.prod(a.shape[1:]))

    def has(self, name: str, width: int | None = None) -> bool:
        key = self.find(name)
        return key is not None and (width is None or self._width(self.cols[key]) == width)

    def column(self, name: str, width: int | None, what: str) -> str:
        key = self.find(name)
        if key is None:
            raise LeWMImportError(f"{self.path}: missing column {name!r} ({what})")
        if width is not None and self._width(self.cols[key]) != width:
            raise LeWMImportError(
                f"{self.path}: column {key!r} has shape {self.cols[key].shape}, expected "
                f"(R, {width}) ({what})"
            )
        return key

    def keys(self) -> list[str]:
        return sorted(self.cols)

    def read(self, key: str, start: int, stop: int, step: int = 1) -> np.ndarray:
        a = self.cols[key][start:stop:step]
        return a.reshape(len(a), -1) if a.ndim == 1 else a


def privileged_episode(env_name: str, rows: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Privileged tokens + restore columns of R recorded states (`LeWMEnv.columns()` each).

    Returns the mapping's dict: obj_pos (R, K, 3), obj_rot (R, K, 9), ee_pos (R, 3),
    ee_rot (R, 9), ee_open (R, 1), slot_mask (K,), obj_geom (K, G), obj_extent (K, 3),
    qpos, qvel, sim_state (R, ...).
    """
    cols = {k: np.stack([np.asarray(r[k], np.float64).reshape(-1) for r in rows]) for k in rows[0]}
    src = ArraySource(cols, name=f"<{env_name} env>")
    return MAPPINGS[env_name](src).episode(0, 1)
