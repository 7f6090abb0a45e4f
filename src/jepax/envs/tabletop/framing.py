"""How much of the work a camera sees: each asset's pixel footprint and the gripper's visibility.

A small world model trained at 64 px only learns what the pixels show. This module measures, for
a camera of `scene.CAMERAS` and a frame size, (1) how many pixels each asset covers at the
layouts the suite's configurations actually sample, read off MuJoCo's segmentation render (the
geoms of the asset's slot), and (2) whether the gripper is in frame at every step of the scripted
experts' episodes (the phases of every family: reach, grasp, lift, carry, place, push, toss).

    jepax show camera=workspace image_size=64    # prints `framing_report`

Numbers are per asset over all configurations containing it: the smallest, median and largest
footprint (pixels, and the side of the equivalent square), so "a block is ~4 px" becomes a
measurement instead of a guess.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from jepax.envs.tabletop.env import TabletopEnv

_GRIPPER_BODIES = ("rightclaw", "leftclaw", "rightpad", "leftpad")
"""The fingers (claws and pads): what must stay in frame for a model to see a grasp."""


@dataclass
class AssetFootprint:
    """Pixels an asset covers over the sampled layouts (visible pixels: occlusion counts)."""

    asset: str
    n_layouts: int
    min_px: int
    median_px: float
    max_px: int

    @property
    def min_side(self) -> float:
        """Side (px) of a square with the smallest footprint's area."""
        return float(np.sqrt(self.min_px))


@dataclass
class GripperVisibility:
    """The gripper over expert episodes of one configuration.

    In frame: both finger pads project inside the image (whatever stands in front of them).
    Visible: at least one pixel of the claws or pads is drawn (a tall can or thermos between
    the camera and a grasp hides the fingers while they are in frame)."""

    config: str
    steps: int
    steps_in_frame: int
    steps_visible: int
    min_px: int


class _Segmenter:
    """MuJoCo's segmentation render of an env's camera: (S, S) geom id per pixel (-1: none)."""

    def __init__(self, env: TabletopEnv):
        self.env = env
        self.renderer = mujoco.Renderer(env.model, env.image_size, env.image_size)
        self.renderer.enable_segmentation_rendering()

    def __call__(self) -> np.ndarray:
        self.renderer.update_scene(self.env.data, camera=self.env.camera)
        seg = self.renderer.render()
        return np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)

    def close(self) -> None:
        self.renderer.close()


def _slot_geoms(env: TabletopEnv, slot: int) -> np.ndarray:
    b = env.model.body(f"obj{slot}").id
    return np.arange(
        env.model.body_geomadr[b], env.model.body_geomadr[b] + env.model.body_geomnum[b]
    )


def project(env: TabletopEnv, points: np.ndarray) -> np.ndarray:
    """(N, 2) pixel coordinates (column, row) of world points (N, 3) in the env's camera."""
    cam = env.model.camera(env.camera).id
    pos, rot = env.data.cam_xpos[cam], env.data.cam_xmat[cam].reshape(3, 3)
    local = (np.asarray(points) - pos) @ rot  # camera frame: x right, y up, looking along -z
    f = env.image_size / 2 / np.tan(np.deg2rad(env.model.cam_fovy[cam]) / 2)
    col = env.image_size / 2 + f * local[:, 0] / -local[:, 2]
    row = env.image_size / 2 - f * local[:, 1] / -local[:, 2]
    return np.stack([col, row], -1)


def _pads_in_frame(env: TabletopEnv) -> bool:
    uv = project(env, np.stack([env.data.xpos[b] for b in env._pads]))
    return bool(np.all((uv >= 0) & (uv < env.image_size)))


def _gripper_geoms(env: TabletopEnv) -> np.ndarray:
    m = env.model
    bodies = {
        m.body(n).id
        for n in _GRIPPER_BODIES
        if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) >= 0
    }
    return np.flatnonzero(np.isin(m.geom_bodyid, list(bodies)))


def asset_footprints(
    camera: str, image_size: int = 64, layouts: int = 12, seed: int = 0, configs=None
) -> list[AssetFootprint]:
    """Footprint of every asset at `layouts` sampled initial layouts of each configuration
    that contains it (the configuration's own `sample`, so positions are the suite's)."""
    from jepax.envs.tabletop.tasks import get_config, known_configs

    per_asset: dict[str, list[int]] = {}
    for name in known_configs(list(configs or [])):
        cfg = get_config(name)
        env = TabletopEnv(cfg.asset_names, image_size, camera=camera)
        segment = _Segmenter(env)
        rng = np.random.default_rng(seed)
        try:
            for _ in range(layouts):
                env.set_placements(cfg.sample(rng).placements)
                seg = segment()
                for slot, asset in enumerate(cfg.asset_names):
                    px = int(np.isin(seg, _slot_geoms(env, slot)).sum())
                    per_asset.setdefault(asset, []).append(px)
        finally:
            segment.close()
            env.close()
    return [
        AssetFootprint(a, len(v), int(np.min(v)), float(np.median(v)), int(np.max(v)))
        for a, v in sorted(per_asset.items())
    ]


def gripper_visibility(
    camera: str, image_size: int = 64, episodes: int = 1, seed: int = 0, configs=None
) -> list[GripperVisibility]:
    """Run the clean scripted expert of each configuration and count, at every environment
    step, the gripper's visible pixels (its claws and pads)."""
    from jepax.data.noise import ExpertNoise, NoiseLevel
    from jepax.envs.tabletop.tasks import get_config, known_configs

    out = []
    for name in known_configs(list(configs or [])):
        cfg = get_config(name)
        env = TabletopEnv(cfg.asset_names, image_size, camera=camera)
        geoms = _gripper_geoms(env)
        segment = _Segmenter(env)
        rng = np.random.default_rng(seed)
        counts, in_frame = [], []
        try:
            for _ in range(episodes):
                sc = cfg.sample(rng)
                env.set_placements(sc.placements)
                expert = cfg.make_expert(sc, ExpertNoise(NoiseLevel(), rng))
                for _step in range(cfg.max_steps):
                    env.step(expert.act(env))
                    counts.append(int(np.isin(segment(), geoms).sum()))
                    in_frame.append(_pads_in_frame(env))
                    if expert.done:
                        break
        finally:
            segment.close()
            env.close()
        c = np.asarray(counts)
        out.append(
            GripperVisibility(name, len(c), int(sum(in_frame)), int((c > 0).sum()), int(c.min()))
        )
    return out


def framing_report(
    camera: str, image_size: int = 64, layouts: int = 12, episodes: int = 1, configs=None
) -> str:
    """The footprints and gripper visibility of `camera` as a printable table (`configs`: the
    configurations measured, default all)."""
    lines = [f"camera {camera} at {image_size} px: asset footprints over sampled layouts"]
    lines.append(
        f"  {'asset':<14} {'layouts':>7} {'min px':>7} {'(side)':>7} {'median':>7} {'max':>5}"
    )
    for f in asset_footprints(camera, image_size, layouts, configs=configs):
        lines.append(
            f"  {f.asset:<14} {f.n_layouts:>7} {f.min_px:>7} {f.min_side:>6.1f}p "
            f"{f.median_px:>7.0f} {f.max_px:>5}"
        )
    lines.append("gripper in frame over clean expert episodes (every env step)")
    for g in gripper_visibility(camera, image_size, episodes, configs=configs):
        lines.append(
            f"  {g.config:<24} in frame {g.steps_in_frame}/{g.steps} steps, fingers drawn "
            f"{g.steps_visible}/{g.steps} (fewest {g.min_px} px)"
        )
    return "\n".join(lines)
