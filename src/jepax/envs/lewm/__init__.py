"""LeWM's four single-task environments (Push-T, Two-Room, OGBench-Cube, Reacher) as jepax
environments: adapters over stable-worldmodel 0.1.1 with privileged state in the unified
interface (`base.LeWMEnv`, a `jepax.envs.single_task.SingleTaskEnv` mapped by LeWM's column
mappings; per-environment token contents are documented in each module and in
`jepax.envs.lewm.mappings`).

    env = make_env("tworoom", image_size=64)
    env.reset(seed=3); env.step(np.zeros(2)); env.frame()   # (64, 64, 3) uint8

Each is a suite (`JEPAX_SUITES`, `jepax.envs.single_task.SingleTaskSuite`, registered by
`jepax.envs.suites.REGISTRY`) with LeWM's collection policy, the report's label, the paper's
row order, and the seed keys and corpus labels of every corpus collected so far.
"""

from __future__ import annotations

import importlib

from jepax.envs.lewm.base import LeWMEnv
from jepax.envs.single_task import SingleTaskSuite
from jepax.envs.suites import CollectDefaults

ADAPTERS = {
    "pusht": "jepax.envs.lewm.pusht:PushTEnv",
    "tworoom": "jepax.envs.lewm.tworoom:TwoRoomEnv",
    "cube": "jepax.envs.lewm.cube:CubeEnv",
    "reacher": "jepax.envs.lewm.reacher:ReacherEnv",
}
SUITES = tuple(ADAPTERS)


def adapter_class(name: str) -> type[LeWMEnv]:
    if name not in ADAPTERS:
        raise ValueError(f"unknown LeWM environment {name!r}; expected one of {', '.join(SUITES)}")
    module, cls = ADAPTERS[name].split(":")
    return getattr(importlib.import_module(module), cls)


def make_env(name: str, image_size: int = 64, seed: int = 0) -> LeWMEnv:
    """Build the adapter of environment `name` (raises SWMUnavailable without the extra)."""
    return adapter_class(name)(image_size=image_size, seed=seed)


COLLECT_DEFAULTS = {
    "pusht": CollectDefaults("weak", 0.0, 200, False),
    "tworoom": CollectDefaults("expert", 0.5, 200, False),
    "cube": CollectDefaults("expert", 0.1, 200, False),
    "reacher": CollectDefaults("random", 0.0, 200, False),
}
"""LeWM's collection policy per environment (Two-Room and Cube experts with action noise for
coverage; Push-T's weak policy; Reacher random) and our episode length in env steps."""
LABELS = {"tworoom": "Two-Room", "cube": "OGBench-Cube", "pusht": "Push-T", "reacher": "Reacher"}
REPORT_ORDER = ("tworoom", "cube", "pusht", "reacher")
"""The order of the paper's Tables 1 and 2."""

JEPAX_SUITES = tuple(
    SingleTaskSuite(
        name=name,
        env_class=ADAPTERS[name],
        label=LABELS[name],
        report_order=REPORT_ORDER.index(name),
        collect_defaults=COLLECT_DEFAULTS[name],
        seed_key=i,  # the index in SUITES: the episode seeds of every corpus collected so far
        corpus_config=f"lewm-{name}",
        corpus_group="lewm",
    )
    for i, name in enumerate(SUITES)
)
