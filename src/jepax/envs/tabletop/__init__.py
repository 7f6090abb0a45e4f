"""The multi-task tabletop suite, registered as `tabletop` (`jepax.envs.tabletop.suite`)."""

from jepax.envs.tabletop.suite import TabletopSuite

JEPAX_SUITES = (TabletopSuite(),)
"""The target of `jepax.envs.suites.REGISTRY`'s `tabletop`."""
