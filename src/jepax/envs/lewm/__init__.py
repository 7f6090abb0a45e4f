"""LeWM's four single-task environments (Push-T, Two-Room, OGBench-Cube, Reacher) as jepax
environments: adapters over stable-worldmodel 0.1.1 with privileged state in the unified
interface (`base.LeWMEnv`; per-environment token contents are documented in each module and in
`jepax.data.lewm_import`).

    env = make_env("tworoom", image_size=64)
    env.reset(seed=3); env.step(np.zeros(2)); env.frame()   # (64, 64, 3) uint8
"""

from __future__ import annotations

import importlib

from jepax.envs.lewm.base import LeWMEnv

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
