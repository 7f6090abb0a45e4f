"""Single-task suites: one env class behind the `Suite` protocol.

LeWM's four environments (`jepax.envs.lewm`) and any env written against the same small
surface (`jepax.envs.lewm.base.LeWMEnv`: reset / step / frame / columns / sim_state / restore /
set_goal / success / make_policy, plus the `privileged_episode` mapping) share one pipeline
(`jepax.pipelines.SingleTaskPipeline`: the single-task collector, LeWM's control protocol with
CEM, a goal `goal_offset` env steps ahead and a `budget`, the single-task demo), the
single-task forecast protocol and the Table 1-2 report section. `SingleTaskSuite` is the
environment side of that: the env class and a few labels, and LeWM's scenario sampler
(`sample_lewm_scenarios`).

    JEPAX_SUITES = (
        SingleTaskSuite(
            name="myenv", env_class="mypkg.myenv:MyEnv", label="My env", report_order=10,
            seed_key=zlib.crc32(b"myenv"), corpus_config="myenv", corpus_group="myenv",
            collect_defaults=CollectDefaults("expert", 0.1, 200, False),
        ),
    )
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from jepax.envs.scenarios import Scenario
from jepax.envs.suites import CollectDefaults, ControlDefaults
from jepax.errors import UsageError

if TYPE_CHECKING:
    from jepax.envs.lewm.base import LeWMEnv


@dataclass(frozen=True)
class SingleTaskSuite:
    """A `jepax.envs.suites.Suite` made of one single-task env class.

    Attributes:
        name: the manifest's `suite` and the command line's `suite=`.
        env_class: "module:Class" of the env (a `LeWMEnv` subclass), imported on first use.
        label: the report's name of the environment.
        report_order: position of its rows in the report's tables.
        seed_key: keys its episode seeds (`jepax.collect.single_task.episode_seed`); LeWM's
            envs keep their indices 0-3 so their corpora are unchanged.
        collect_defaults: policy, noise, episode length, stop_on_success of `jepax collect`.
        corpus_config, corpus_group: the configuration and group labels of its corpora.
        control_defaults: the planner `jepax demo` / `sweep` evaluate trained runs with.
    """

    name: str
    env_class: str
    label: str
    report_order: int
    seed_key: int
    collect_defaults: CollectDefaults
    corpus_config: str
    corpus_group: str
    control_defaults: ControlDefaults = ControlDefaults(planner="cem", action_prior=False)
    pipeline: ClassVar[str] = "single_task"
    report_section: ClassVar[str] = "singletask"
    probe_protocol: ClassVar[str] = "singletask"

    # ---------------------------------------------------------------- the env
    @property
    def env_type(self) -> type[LeWMEnv]:
        module, cls = self.env_class.split(":")
        return getattr(importlib.import_module(module), cls)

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
