"""Single-task suites: one env class behind the `Suite` protocol.

LeWM's four environments (`jepax.envs.lewm`) and any env written against the same small
surface (`jepax.envs.lewm.base.LeWMEnv`: reset / step / frame / columns / sim_state / restore /
set_goal / success / make_policy, plus the `privileged_episode` mapping) share one pipeline:
the single-task collector (`jepax.collect.single_task`), LeWM's control protocol
(`jepax.eval.control.single_task`: CEM, a goal `goal_offset` env steps ahead, a `budget`), the
single-task forecast protocol, the Table 1-2 report section, and `jepax demo`'s single-task
stages. `SingleTaskSuite` is that pipeline, parameterised by the env class and a few labels.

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

from jepax.envs.suites import CollectDefaults, ControlDefaults
from jepax.errors import UsageError

if TYPE_CHECKING:
    from jepax.envs.lewm.base import LeWMEnv

CONFIGS = {
    "collect": ("collect_lewm", ("collect_lewm",)),
    "control": ("control_lewm", ("search", "control_lewm")),
}
"""The Hydra configs of the single-task collector and control protocol (conf/*_lewm*)."""


@dataclass(frozen=True)
class SingleTaskSuite:
    """A `jepax.envs.suites.Suite` made of one single-task env class.

    Attributes:
        name: the manifest's `suite` and the command line's `suite=`.
        env_class: "module:Class" of the env (a `LeWMEnv` subclass), imported on first use.
        label: the report's name of the environment.
        report_order: position of its rows in the report's tables.
        seed_key: keys its episode seeds (`collect_lewm.episode_seed`); LeWM's envs keep their
            indices 0-3 so their corpora are unchanged.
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
        from jepax.eval.control.single_task import sample_lewm_scenarios

        return sample_lewm_scenarios(manifest, settings, self.name, accept=accept)

    def success(self, env, **scenario: Any) -> bool:
        return env.success()

    def replay(self, result, scenario, corpus, manifest, planner, history, receding):
        from jepax.eval.control.single_task import _ScenarioRows, run_lewm_scenario

        p = result["protocol"]
        env = self.make_env(manifest["image_size"], seed=p["scenarios"]["seed"])
        rows = _ScenarioRows(corpus, manifest, scenario, history)
        try:
            rec = run_lewm_scenario(scenario, rows, env, planner, history, receding, record=True)
        finally:
            env.close()
        return rec, rows.goal_frame

    # ---------------------------------------------------------------- commands
    def config(self, command: str) -> tuple[str, tuple[str, ...]] | None:
        return CONFIGS.get(command)

    def collect(self, cfg) -> Path:
        from omegaconf import OmegaConf

        from jepax.cli import default_out
        from jepax.collect.single_task import LeWMCollectConfig, collect_lewm

        c = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(LeWMCollectConfig), cfg))
        c.out = c.out or default_out(f"corpus-{c.suite}")
        print(f"jepax collect: suite={c.suite} preset={c.preset} -> {c.out}")
        collect_lewm(c)
        print(f"corpus written to {c.out} (manifest: {Path(c.out) / 'manifest.json'})")
        return Path(c.out)

    def control(self, cfg) -> Path:
        from omegaconf import OmegaConf

        from jepax.cli import default_out
        from jepax.eval.control.single_task import LeWMControlConfig, run_lewm_control

        c = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(LeWMControlConfig), cfg))
        if not c.data:
            raise UsageError("jepax control needs data=<corpus dir>")
        c.out = c.out or default_out(f"control-{c.planner.name}")
        print(f"jepax control (LeWM protocol): planner={c.planner.name} run={c.run} -> {c.out}")
        path = run_lewm_control(c)
        print(f"control results written to {path}")
        return path

    def demo(self, cfg, command: Callable[[list[str]], None]) -> Path:
        from jepax.demo import run_lewm_demo

        return run_lewm_demo(cfg, command, self.control_defaults.planner)  # CEM: LeWM's
