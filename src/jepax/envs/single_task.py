"""The single-task surface: an environment (`SingleTaskEnv`) and its registration as a suite
(`SingleTaskSuite`).

LeWM's four environments (`jepax.envs.lewm`) and any env written against `SingleTaskEnv` share
one pipeline (`jepax.pipelines.SingleTaskPipeline`: the single-task collector, LeWM's control
protocol with CEM, a goal `goal_offset` env steps ahead and a `budget`, the single-task demo),
the single-task forecast protocol and the Table 1-2 report section. Bringing an environment
is three steps (README, "Adding your own environment"):

    class MyEnv(SingleTaskEnv):          # the env: the methods documented below
        name, action_dim, policies = "myenv", 2, ("expert", "random")
        ...

    SUITE = SingleTaskSuite(             # its suite: seed key and corpus labels from the name
        name="myenv", env_class="mypkg.myenv:MyEnv", label="My env",
        collect_defaults=CollectDefaults("expert", 0.1, 200, False),
    )

and one registration line naming `"mypkg.myenv:SUITE"`: in `jepax.envs.suites.REGISTRY` for a
module of this package, or an entry point ``myenv = "mypkg.myenv:SUITE"`` of the group
``jepax.suites`` for an installed package (`jepax.envs.suites`).

Shapes: S image side, A action width, K = `jepax.state.schema.NUM_SLOTS` object slots,
G = `GEOM_DIM`, R recorded states (rows) of an episode, D the length of a restore vector.
"""

from __future__ import annotations

import importlib
import zlib
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from jepax.envs.scenarios import Scenario
from jepax.envs.suites import CollectDefaults, ControlDefaults, SuiteLoadError
from jepax.errors import UsageError
from jepax.state.schema import GEOM_DIM, NUM_SLOTS

# ------------------------------------------------------------------------------- the env

ROW_KEYS: dict[str, tuple[int, ...]] = {
    "obj_pos": (NUM_SLOTS, 3),
    "obj_rot": (NUM_SLOTS, 9),
    "ee_pos": (3,),
    "ee_rot": (9,),
    "ee_open": (1,),
}
"""Per-state keys of the unified interface (`jepax.state.schema`) and the shape of one state's
value: object positions, row-major object rotations, effector position, rotation, opening."""
STATIC_KEYS: dict[str, tuple[int, ...]] = {
    "slot_mask": (NUM_SLOTS,),
    "obj_geom": (NUM_SLOTS, GEOM_DIM),
    "obj_extent": (NUM_SLOTS, 3),
}
"""Per-episode keys of the unified interface: which slots hold an object, their SDF
descriptors (`jepax.state.sdf.primitives_descriptor`) and half-extents."""


class SingleTaskEnv(ABC):
    """One single-task environment: what `SingleTaskSuite` and the single-task pipeline call.

    Subclass it, set the three class attributes and implement the abstract methods; the
    others have defaults. Who calls what:

    - collection (`jepax collect suite=<name>`, `jepax.collect.single_task.record_episode`):
      the constructor (`SingleTaskSuite.make_env`) once per shard, then per episode `reset(seed)`,
      `make_policy(kind, rng, noise)`, `frame()` and `columns()` of the first state, and per
      env step `policy()` then `step(action)`; every `frameskip`-th step `frame()` and
      `columns()` again (a corpus row). When `step` reports the goal reached, the episode is a
      success and ends (`stop_on_success`) or goes on after `next_goal(seed)`. At the end of
      an episode `privileged_episode` maps its recorded `columns()` to the stored tokens and
      restore columns.
    - control (`jepax control`, `jepax.eval.control.single_task`): per scenario
      `restore(start)` and `set_goal(goal)` with the corpus's `sim_state` rows, `success()`
      (is the start already solved), then per env step `step(action)`, `success()`, and
      `frame()` after each executed action block.
    - `close()` once, when the caller is done with the env.

    Actions are (A,) float arrays in [-1, 1] (the callers clip; collection passes float32).
    Frames are (S, S, 3) uint8 RGB. Restore vectors (`sim_state`) are (D,) float64.

    Args:
        image_size: side S of the frames `frame()` returns.
        seed: seed of the env's own random streams (layouts come from `reset(seed)`). The
            constructor must leave the env in a state `frame()`, `reset` and `restore` accept
            (LeWM's envs reset to `seed`).
    """

    name: ClassVar[str]
    """The suite name (the manifest's `suite`, `suite=`); error messages name the env by it."""
    action_dim: ClassVar[int]
    """A: width of one action; every entry in [-1, 1] (rescale native units inside `step`)."""
    policies: ClassVar[tuple[str, ...]]
    """Collection policies `make_policy` accepts (the suite's `collect_defaults.policy` is one
    of them; `jepax collect policy=` picks another)."""

    def __init__(self, image_size: int = 64, seed: int = 0) -> None:
        self.image_size = int(image_size)
        self.seed = int(seed)

    # ------------------------------------------------------------------ collection
    @abstractmethod
    def reset(self, seed: int) -> None:
        """Start a new episode with the layout (initial state and goal) that `seed` draws; the
        same seed gives the same episode. Called before every collected episode."""

    @abstractmethod
    def step(self, action: np.ndarray) -> bool:
        """Advance one env step with `action` (A,) in [-1, 1].

        Returns:
            True when this step reached the goal (the env's own `terminated`, typically
            `success()`): collection marks the episode a success and then stops or calls
            `next_goal`. An env without a goal during collection returns False.
        """

    @abstractmethod
    def frame(self) -> np.ndarray:
        """(S, S, 3) uint8 RGB frame of the current state (S = `image_size`); a new array, not
        a view the next step overwrites."""

    @abstractmethod
    def columns(self) -> dict[str, np.ndarray]:
        """A snapshot of the current state: name -> array, copies (the collector keeps R of
        them and hands the list to `privileged_episode`). Any names and shapes your own
        `privileged_episode` reads; with the default one, the unified interface itself (see
        `privileged_episode`)."""

    @abstractmethod
    def make_policy(
        self, kind: str, rng: np.random.Generator, noise: float
    ) -> Callable[[], np.ndarray]:
        """A collection policy for the episode `reset` just started: a callable returning the
        next action (A,) in [-1, 1] for the current state, called once before every `step`.

        Args:
            kind: one of `policies` (raise ValueError naming them for another).
            rng: the policy's random stream for this episode.
            noise: std of the Gaussian noise an expert adds to its actions (coverage);
                ignored by policies without an expert.
        """

    def next_goal(self, seed: int) -> None:
        """Draw a new goal, keeping the current state: collection with `stop_on_success=false`
        calls it after `step` reported the goal reached. Default: a no-op (an env whose policy
        does not pursue goals)."""
        return None

    @classmethod
    def privileged_episode(cls, rows: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        """The unified interface and restore columns of R recorded states (`columns()` each).

        Returns:
            obj_pos (R, K, 3), obj_rot (R, K, 9) row-major, ee_pos (R, 3), ee_rot (R, 9)
            row-major, ee_open (R, 1) (float32; native units of the env, unused slots zero);
            slot_mask (K,) bool, obj_geom (K, G), obj_extent (K, 3) half-sizes (float32, of
            the episode); qpos (R, ...), qvel (R, ...), sim_state (R, D) float64 (the restore
            columns: a corpus row's `sim_state` is what control passes to `restore`).

        The default reads those keys from the states themselves: `columns()` returns, per
        state, obj_pos, obj_rot, ee_pos, ee_rot, ee_open (`ROW_KEYS`: any array of the
        right size, e.g. obj_rot (K, 3, 3)), slot_mask, obj_geom, obj_extent (`STATIC_KEYS`,
        read from the first state) and sim_state (D,) (equal to `sim_state()`), optionally
        qpos and qvel (default: qpos = sim_state, qvel empty); other keys are ignored. An env
        whose `columns()` record something else (LeWM's: the columns of its released files,
        `jepax.envs.lewm.base.LeWMEnv`) overrides this with its mapping. A state missing a key
        raises UsageError naming them.
        """
        return unified_episode(rows, f"{cls.__name__}.columns()")

    # ------------------------------------------------------------------ control
    @abstractmethod
    def sim_state(self) -> np.ndarray:
        """(D,) float64 restore vector of the current state, what `restore` accepts (equal to
        the `sim_state` that `privileged_episode` records for this state)."""

    @abstractmethod
    def restore(self, sim_state: np.ndarray) -> None:
        """Put the env in the state `sim_state` (D,) (a corpus row's); the goal `set_goal` set
        is kept, and `frame()` then shows that state."""

    @abstractmethod
    def set_goal(self, sim_state: np.ndarray) -> None:
        """Make the state `sim_state` (D,) the goal `success` tests against (control: the
        scenario's goal row); the current state is kept."""

    @abstractmethod
    def success(self) -> bool:
        """The env's own success predicate: the current state against the goal (`reset`'s, or
        the one `set_goal` set)."""

    def close(self) -> None:
        """Release the simulator and renderer (an EGL context must not outlive its env).
        Default: nothing to release."""
        return None


def unified_episode(rows: list[dict[str, np.ndarray]], where: str) -> dict[str, np.ndarray]:
    """`SingleTaskEnv.privileged_episode`'s default: R states already in the unified interface
    (`ROW_KEYS`, `STATIC_KEYS`, sim_state; optional qpos, qvel) stacked and checked; `where`
    names the states' source in errors."""
    if not rows:
        raise UsageError(f"{where}: no recorded states")
    missing = [k for k in (*ROW_KEYS, *STATIC_KEYS, "sim_state") if k not in rows[0]]
    if missing:
        raise UsageError(
            f"{where} lacks {', '.join(missing)}: the default privileged_episode reads the "
            "unified interface from the recorded states (jepax.envs.single_task."
            "SingleTaskEnv.privileged_episode); record those keys or override privileged_episode"
        )

    def shaped(k: str, value, shape: tuple[int, ...], dtype) -> np.ndarray:
        a = np.asarray(value, dtype)
        if a.size != int(np.prod(shape)):
            raise UsageError(f"{where}[{k!r}] has shape {a.shape}, expected {shape}")
        return a.reshape(shape)

    out = {
        k: np.stack([shaped(k, r[k], shape, np.float32) for r in rows])
        for k, shape in ROW_KEYS.items()
    }
    first = rows[0]
    out["slot_mask"] = shaped("slot_mask", first["slot_mask"], STATIC_KEYS["slot_mask"], bool)
    for k in ("obj_geom", "obj_extent"):
        out[k] = shaped(k, first[k], STATIC_KEYS[k], np.float32)
    for k in ("sim_state", "qpos", "qvel"):
        if k in first:
            vectors = [np.asarray(r[k], np.float64).reshape(-1) for r in rows]
            if len({len(v) for v in vectors}) > 1:
                raise UsageError(f"{where}[{k!r}] changes length within the episode")
            out[k] = np.stack(vectors)
    out.setdefault("qpos", out["sim_state"].copy())
    out.setdefault("qvel", np.zeros((len(rows), 0)))
    return out


def split_qpos_qvel(sim_state: np.ndarray, nq: int, nv: int, env: str):
    """A MuJoCo env's (nq + nv,) restore vector -> (qpos (nq,), qvel (nv,)), or a ValueError
    naming `env`."""
    s = np.asarray(sim_state, np.float64).reshape(-1)
    if s.shape != (nq + nv,):
        raise ValueError(
            f"{env} sim_state must have shape ({nq + nv},) = qpos ({nq}) | qvel ({nv}), "
            f"got {s.shape}"
        )
    return s[:nq], s[nq:]


# ------------------------------------------------------------------------------- the suite


@dataclass(frozen=True)
class SingleTaskSuite:
    """A `jepax.envs.suites.Suite` made of one `SingleTaskEnv` class.

    Attributes:
        name: the manifest's `suite` and the command line's `suite=`.
        env_class: "module:Class" of the env (a `SingleTaskEnv` subclass), imported on first
            use (so listing suites imports no simulator).
        label: the report's name of the environment.
        collect_defaults: policy, noise, episode length, stop_on_success of `jepax collect`.
        report_order: position of its rows in the report's tables (default 10: after LeWM's
            four, 0-3; equal orders sort by name).
        control_defaults: the planner `jepax demo` / `sweep` evaluate trained runs with.
        seed_key: keys its episode seeds (`jepax.collect.single_task.episode_seed`); default
            the CRC-32 of `name`, a stream no other suite keys. LeWM's envs keep their indices
            0-3 so their corpora are unchanged.
        corpus_config, corpus_group: the configuration and group labels of its corpora (the
            manifest's `configs`, the shards' `config` / `group`); default `name` each.
    """

    name: str
    env_class: str
    label: str
    collect_defaults: CollectDefaults
    report_order: int = 10
    control_defaults: ControlDefaults = ControlDefaults(planner="cem", action_prior=False)
    seed_key: int | None = None
    corpus_config: str | None = None
    corpus_group: str | None = None
    pipeline: ClassVar[str] = "single_task"

    def __post_init__(self) -> None:
        # frozen: the defaults derived from the name are set once, here
        if self.seed_key is None:
            object.__setattr__(self, "seed_key", zlib.crc32(self.name.encode()))
        for label in ("corpus_config", "corpus_group"):
            if getattr(self, label) is None:
                object.__setattr__(self, label, self.name)

    # ---------------------------------------------------------------- the env
    @property
    def env_type(self) -> type[SingleTaskEnv]:
        """The env class (`env_class` imported); SuiteLoadError when its module fails."""
        module, _, cls = self.env_class.partition(":")
        try:
            return getattr(importlib.import_module(module), cls)
        except (ImportError, AttributeError) as e:
            raise SuiteLoadError(
                f"suite {self.name!r}: env_class {self.env_class!r} cannot be loaded: "
                f"{type(e).__name__}: {' '.join(str(e).split())}"
            ) from e

    @property
    def action_dim(self) -> int:
        return self.env_type.action_dim

    @property
    def policies(self) -> tuple[str, ...]:
        return self.env_type.policies

    def make_env(self, image_size: int = 64, seed: int = 0, config: str | None = None):
        """The env at frame side `image_size`, its RNG streams seeded by `seed`."""
        return self.env_type(image_size=image_size, seed=seed)

    def record(self, env) -> dict[str, np.ndarray]:
        return env.columns()

    def privileged(self, states: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        return self.env_type.privileged_episode(states)

    # ---------------------------------------------------------------- control
    def sample_scenarios(self, corpus: Path, manifest: dict, settings, accept=None) -> list:
        return sample_lewm_scenarios(manifest, settings, self.name, accept=accept)

    def success(self, env, **scenario: Any) -> bool:
        return env.success()


MAX_DRAWS_PER_SCENARIO = 50
"""With `unsolved_only`, candidates drawn per wanted scenario before giving up."""


def sample_lewm_scenarios(
    manifest: dict, sc: Any, suite: str, accept: Callable | None = None
) -> list[Scenario]:
    """LeWM's protocol: `sc.n` scenarios (`sc`: `jepax control`'s `scenarios`, i.e.
    `jepax.eval.control.single_task.LeWMScenarioConfig`): an eligible episode drawn
    uniformly, then a start row uniformly among the rows with a goal `goal_offset` env steps
    later inside the episode (seeded). A scenario's `family` is the environment's name, so
    per-family tables and `jepax stats` read these results as the tabletop harness's.
    `accept(scenario) -> bool`, when given, rejects candidates (the draw goes on from the same
    stream, so it stays a function of the seed)."""
    f = int(manifest["action"]["frameskip"])
    if sc.goal_offset % f or sc.budget % f:
        raise UsageError(
            f"goal_offset ({sc.goal_offset}) and budget ({sc.budget}) must be multiples of the "
            f"corpus's frameskip {f}"
        )
    off, budget = sc.goal_offset // f, sc.budget // f
    if sc.split not in manifest["splits"]:
        raise UsageError(f"unknown split {sc.split!r}; the corpus has {sorted(manifest['splits'])}")
    eligible = [i for i in manifest["splits"][sc.split] if manifest["episodes"][i]["length"] > off]
    if not eligible:
        raise UsageError(
            f"no {sc.split}-split episode has more than {off} rows (goal offset {sc.goal_offset} "
            "env steps); collect longer episodes"
        )
    rng = np.random.default_rng(sc.seed)
    out: list[Scenario] = []
    for _ in range(sc.n * (MAX_DRAWS_PER_SCENARIO if accept else 1)):
        if len(out) == sc.n:
            break
        ep = int(eligible[rng.integers(len(eligible))])
        e = manifest["episodes"][ep]
        start = int(rng.integers(e["length"] - off))
        cand = Scenario(len(out), ep, e["config"], suite, start, start + off, budget)
        if accept is None or accept(cand):
            out.append(cand)
    if len(out) < sc.n:
        raise UsageError(
            f"only {len(out)} of {sc.n} scenarios found whose start does not already meet the "
            f"goal in {MAX_DRAWS_PER_SCENARIO * sc.n} draws; lower scenarios.n"
        )
    return out
