"""The multi-task tabletop suite as a `jepax.envs.suites.Suite`.

Its pipeline is its own (`jepax.pipelines.TabletopPipeline`): the tiered waypoint-expert
collector (noise calibration, configurations x tiers), per-family control with z-CEM through an
action prior, and `jepax demo suite=tabletop` with imagination. Here: the scene, its privileged
state, the per-family control scenarios from the experts' subtask segments
(`jepax.envs.tabletop.scenarios`) and the family predicates; the multi-task forecast protocol
and the Table 4-5 report section.
Heavy modules (MuJoCo, Meta-World) are imported only when a member needs them.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from jepax.data.batch import ACTION_DIM
from jepax.envs.suites import ControlDefaults
from jepax.envs.tabletop.assets import asset_descriptor
from jepax.state.schema import GEOM_DIM, NUM_SLOTS

_STATIC = ("slot_mask", "obj_geom", "obj_extent")


class TabletopSuite:
    """The tabletop suite: up to K objects on the Sawyer arm's table, 22+ configurations."""

    name = "tabletop"
    label = "tabletop"  # as the reports have always named it
    report_order = -1  # before the single-task environments
    pipeline = "tabletop"
    action_dim = ACTION_DIM
    policies = ("expert",)
    """The waypoint experts, collected at the noise tiers of conf/collect."""
    collect_defaults = None  # tiers per configuration: conf/collect/*.yaml
    control_defaults = ControlDefaults(planner="zcem", action_prior=True)
    seed_key = corpus_config = corpus_group = None  # the single-task collector's only

    # ---------------------------------------------------------------- the env
    def make_env(self, image_size: int = 64, seed: int = 0, config: str | None = None):
        """The scene of configuration `config` (`jepax.envs.tabletop.tasks.REGISTRY`); the
        env is deterministic, layouts come from the configuration's `sample(rng)`."""
        from jepax.envs.tabletop.env import TabletopEnv
        from jepax.envs.tabletop.tasks import REGISTRY, get_config

        if config is None:
            raise ValueError(f"the tabletop env needs config=<name>; known: {sorted(REGISTRY)}")
        return TabletopEnv(get_config(config).asset_names, image_size)

    def record(self, env) -> dict[str, np.ndarray]:
        """The env's privileged state, restore vectors and its assets' geometry."""
        geom = np.zeros((NUM_SLOTS, GEOM_DIM), np.float32)
        extent = np.zeros((NUM_SLOTS, 3), np.float32)
        for i, a in enumerate(env.assets):
            geom[i] = asset_descriptor(a.name)
            extent[i] = a.half_extents
        return {
            **env.privileged_state(),
            "obj_geom": geom,
            "obj_extent": extent,
            "qpos": env.qpos(),
            "qvel": env.qvel(),
            "sim_state": env.get_state(),
        }

    def privileged(self, states: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        """Per-row keys stacked to (R, ...); the scene's static keys from the first state."""
        out = {k: np.stack([s[k] for s in states]) for k in states[0] if k not in _STATIC}
        return {**out, **{k: states[0][k] for k in _STATIC}}

    # ---------------------------------------------------------------- control
    def sample_scenarios(self, corpus: Path, manifest: dict, settings, accept=None) -> list:
        """`jepax.envs.tabletop.scenarios.sample_scenarios` with the control config's `scenarios`
        (per_family, seed, split, families); `accept` filters the draw (ids renumbered)."""
        from jepax.envs.tabletop.scenarios import sample_scenarios

        families = list(settings.families) or None
        drawn = sample_scenarios(
            corpus,
            settings.per_family,
            settings.seed,
            settings.split,
            families,
            getattr(settings, "protocol", "subtask"),
            getattr(settings, "goal_offset", 5),
        )
        kept = [s for s in drawn if accept is None or accept(s)]
        return [replace(s, id=i) for i, s in enumerate(kept)]

    def success(self, env, **scenario: Any) -> bool:
        """The family predicate of configuration `config` on the env's logged trajectory
        toward `task` (what `jepax.eval.control.tabletop.run_scenarios` records)."""
        from jepax.envs.tabletop.tasks import get_config

        cfg = get_config(scenario["config"])
        return bool(cfg.success(env.log.arrays(), scenario["task"], scenario["family"]))
