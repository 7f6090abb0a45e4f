"""Environments: the tabletop suite (`tabletop`) and, later, LeWM's single-task envs (`lewm`).

Rendering is headless: MuJoCo's EGL backend is selected before mujoco is first imported (an
explicit MUJOCO_GL in the environment wins).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
