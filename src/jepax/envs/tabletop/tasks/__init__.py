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
