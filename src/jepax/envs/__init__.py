"""Environments, each registered as a suite (`jepax.envs.suites.REGISTRY`, imported only when
asked for): the multi-task tabletop suite (`tabletop`), LeWM's four single-task envs (`lewm`),
and the other single-task envs, each one module written against `single_task` (README,
"Adding your own environment").

Rendering is headless: MuJoCo's EGL backend is selected before mujoco is first imported (an
explicit MUJOCO_GL in the environment wins).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
