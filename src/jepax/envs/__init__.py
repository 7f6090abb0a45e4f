"""Environments, each registered as a suite (`jepax.envs.suites`): the multi-task tabletop suite
(`tabletop`), LeWM's four single-task envs (`lewm`), and any module here that defines
``JEPAX_SUITES`` (README, "Adding your own environment").

Rendering is headless: MuJoCo's EGL backend is selected before mujoco is first imported (an
explicit MUJOCO_GL in the environment wins).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
