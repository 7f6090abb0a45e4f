"""Interaction groups of the suite; importing this package registers every configuration.

Groups implemented: grasp-move-place, stacking (`grasp_place`), planar pushing (`pushing`).
Insertion, righting/toppling and tossing are added as further modules here.
"""

from jepax.envs.tabletop.tasks import grasp_place, pushing  # noqa: F401
from jepax.envs.tabletop.tasks.base import FAMILIES, REGISTRY, get_config  # noqa: F401
