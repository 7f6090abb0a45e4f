"""Interaction groups of the suite; importing this package registers every configuration.

Groups: grasp-move-place, stacking (`grasp_place`), planar pushing (`pushing`), tossing
(`tossing`), peg/plug insertion (`insertion`) and righting/toppling (`righting`).
"""

from jepax.envs.tabletop.tasks import (  # noqa: F401
    grasp_place,
    insertion,
    pushing,
    righting,
    tossing,
)
from jepax.envs.tabletop.tasks.base import (  # noqa: F401
    EVALUATED_FAMILIES,
    FAMILIES,
    REGISTRY,
    get_config,
)


def known_configs(names: list[str]) -> list[str]:
    """`names` checked against the registry (all configurations when empty), or a
    `jepax.errors.UsageError` naming the unknown ones and the known."""
    from jepax.errors import UsageError

    unknown = [n for n in names if n not in REGISTRY]
    if unknown:
        raise UsageError(f"unknown configurations {unknown}; known: {sorted(REGISTRY)}")
    return list(names) or sorted(REGISTRY)
