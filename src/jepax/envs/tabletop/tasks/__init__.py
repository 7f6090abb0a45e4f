"""Interaction groups of the suite; importing this package registers every configuration.

Groups implemented: grasp-move-place, stacking (`grasp_place`), planar pushing (`pushing`),
tossing (`tossing`) and peg/plug insertion (`insertion`). Righting/toppling is added as a
further module here.
"""

from jepax.envs.tabletop.tasks import grasp_place, insertion, pushing, tossing  # noqa: F401
from jepax.envs.tabletop.tasks.base import FAMILIES, REGISTRY, get_config  # noqa: F401
