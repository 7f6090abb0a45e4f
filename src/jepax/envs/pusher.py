"""Gymnasium's MuJoCo `Pusher-v5` as a suite: the worked example of adding an environment.

This module is the whole integration but one line (README, "Adding your own environment"): an
env class with the single-task surface (`jepax.envs.single_task.SingleTaskEnv`), its mapping
into the unified privileged interface, a scripted pusher, the success test, and its suite
(`JEPAX_SUITES`); the line is its entry `"pusher": "jepax.envs.pusher:JEPAX_SUITES"` in
`jepax.envs.suites.REGISTRY` (an installed package would declare an entry point instead).
After it, `jepax collect suite=pusher`, `train`, `probe`, `control`, `report` and
`jepax demo suite=pusher` work unchanged.

    env = PusherEnv(image_size=64)
    env.reset(seed=3)
    policy = env.make_policy("expert", np.random.default_rng(3), noise=0.1)
    env.step(policy()); env.frame()   # (64, 64, 3) uint8

Scene (gymnasium/envs/mujoco/assets/pusher.xml): a 7-joint arm driven by torque motors
(ctrlrange +-2), no gravity; a puck (a cylinder, radius 0.05 m, half-height 0.05 m) on two
slide joints; a red goal disc (radius 0.08 m) on two slide joints. One env step is
gymnasium's: 5 physics steps of 10 ms (dt = 0.05 s).

Actions: A = 7 in [-1, 1], the motor torques divided by their ctrlrange (2), since the pipeline
(collection, CEM) works in [-1, 1].

Privileged state (world frame, metres; `columns()` -> `privileged_episode`):
    slot 0    the puck: cylinder SDF with the model's radius and half-height, half-extents
              (r, r, h), position = its body position, rotation = its body frame (identity:
              it only slides)
    effector  the fingertip (body `tips_arm`, what Pusher's own observation calls the
              fingertip): position, rotation = its body frame, opening 0
    The goal disc is goal information, never a token.
Restore vector `sim_state` (22,) = qpos (11) | qvel (11): the 7 arm joints, the puck's y and x
slides, the goal's y and x slides.

Layouts (`reset`): gymnasium's reset, then the puck and the goal disc drawn where the arm can
push (`BAND`, `SECTOR`). Contacts: the puck's are made frictional (pusher.xml's are all
frictionless, and a round puck squirts off a frictionless bar).

Success: the puck's centre within the goal disc's radius (read from the model) of the goal, in
the table plane. The goal is the red disc during collection; in control, `set_goal` makes it
the puck position of the scenario's goal state (the disc stays where the corpus row has it).

Collection policies: `expert`, a scripted pusher with Gaussian action noise (`_Pusher`), and
`random`, uniform actions.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np

from jepax.envs.single_task import SingleTaskEnv, SingleTaskSuite, split_qpos_qvel
from jepax.envs.suites import CollectDefaults
from jepax.state.schema import GEOM_DIM, NUM_SLOTS
from jepax.state.sdf import Primitive, primitives_descriptor

CAMERA = {
    "trackbodyid": -1,
    "distance": 1.6,
    "azimuth": 90.0,
    "elevation": -60.0,
    "lookat": np.array([0.35, -0.25, -0.3]),
}
"""The free camera: the table in front of the arm from above and behind the shoulder (the
default, 4 m away, shows the puck as a few pixels at 64 px)."""
GOAL_MIN_DISTANCE = 0.17
"""m; the goal is at least this far from the puck (gymnasium's `reset_model` rule)."""
BAND = (0.5, 0.62)
"""m: the puck and the goal are drawn at these horizontal distances from the shoulder axis.
Gymnasium's own draw puts the puck as close as 0.35 m, where the fingertip cannot get behind
it (the elbow's range ends first); the outer bound leaves room behind a puck pushed toward the
arm (0.72 m of arm)."""
SECTOR = (np.radians(30.0), np.radians(70.0))
"""rad: ... and at these angles about the shoulder from the world x axis (the table in front
of the arm)."""
SLIDES = ("obj_slidex", "obj_slidey", "goal_slidex", "goal_slidey")
"""The slide joints of the puck (`obj`) and the goal disc."""


@functools.cache
def puck_geometry(radius: float, half_height: float) -> tuple[np.ndarray, np.ndarray]:
    """(SDF descriptor (G,), half-extents (3,)) of the puck, a cylinder along z."""
    half = np.array([radius, radius, half_height])
    g = primitives_descriptor([Primitive("cylinder", (radius, half_height))], half)
    return g.astype(np.float32), half.astype(np.float32)


class PusherEnv(SingleTaskEnv):
    """`Pusher-v5` behind the single-task env surface (module docstring).

    Args:
        image_size: side S of the frames, rendered at S x S directly.
        seed: seed of the first episode (`reset(seed)` is called at construction).
    """

    name = "pusher"
    gym_id = "Pusher-v5"
    """The gymnasium id."""
    action_dim = 7
    policies = ("expert", "random")

    def __init__(self, image_size: int = 64, seed: int = 0) -> None:
        super().__init__(image_size, seed)
        import gymnasium as gym
        import mujoco

        self.env = gym.make(
            self.gym_id,
            render_mode="rgb_array",
            width=self.image_size,
            height=self.image_size,
            default_camera_config=CAMERA,
            disable_env_checker=True,
        )
        self.u = self.env.unwrapped  # stepped directly: no TimeLimit (100 steps) wrapper
        m = self.u.model
        self._puck, self._tip, self._goal = (m.body(n).id for n in ("object", "tips_arm", "goal"))
        self._shoulder = m.body("r_shoulder_pan_link").id
        self._qadr = {n: int(m.jnt_qposadr[m.joint(n).id]) for n in SLIDES}
        self._vadr = {n: int(m.jnt_dofadr[m.joint(n).id]) for n in SLIDES}
        self._ctrl = m.actuator_ctrlrange[:, 1].copy()  # (7,) torque limits
        # the puck's visible geom is its cylinder (the body also has an invisible sphere)
        first = m.body_geomadr[self._puck]
        self._puck_size = next(
            m.geom_size[g][:2].copy()
            for g in range(first, first + m.body_geomnum[self._puck])
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER
        )
        # pusher.xml makes every contact frictionless (condim 1): a round puck then squirts
        # sideways off the pushing bar. The puck gets frictional contacts (condim 3, its own
        # friction coefficients), so a bar can carry it; without gravity nothing presses it
        # on the table, so sliding over the table stays free.
        puck_geoms = range(first, first + m.body_geomnum[self._puck])
        m.geom_condim[list(puck_geoms)] = 3
        self.goal_radius = float(m.geom_size[m.body_geomadr[self._goal]][0])
        self.target = np.zeros(2)
        """(2,) xy the success test compares the puck with."""
        self.reset(self.seed)

    # ------------------------------------------------------------------ collection
    def reset(self, seed: int) -> None:
        """New episode from `seed`: gymnasium's reset (arm at rest, small joint velocities),
        then the puck and the goal disc drawn in the band the arm can push in (`BAND`,
        `SECTOR`), at least GOAL_MIN_DISTANCE apart; the goal is the disc."""
        self.env.reset(seed=int(seed))
        rng = np.random.default_rng(seed)
        puck = self._draw_xy(rng)
        self._place(puck, self._draw_xy(rng, away_from=puck))

    def _draw_xy(self, rng: np.random.Generator, away_from=None) -> np.ndarray:
        """(2,) world xy in the pushable band, at least GOAL_MIN_DISTANCE from `away_from`."""
        shoulder = self.u.model.body_pos[self._shoulder][:2]
        while True:
            r, a = rng.uniform(*BAND), rng.uniform(*SECTOR)
            xy = shoulder + r * np.array([np.cos(a), np.sin(a)])
            if away_from is None or np.linalg.norm(xy - away_from) > GOAL_MIN_DISTANCE:
                return xy

    def _place(self, puck_xy: np.ndarray | None, goal_xy: np.ndarray) -> None:
        """Move the puck (unless None) and the goal disc to world xy positions, keeping the
        arm; the goal becomes the disc."""
        m, d = self.u.model, self.u.data
        qpos, qvel = d.qpos.copy(), d.qvel.copy()
        for body, xy in (("obj", puck_xy), ("goal", goal_xy)):
            if xy is None:
                continue
            # both bodies hang from the world unrotated: slide offsets = world xy - body xy
            off = xy - m.body_pos[self._puck if body == "obj" else self._goal][:2]
            qpos[self._qadr[f"{body}_slidex"]], qpos[self._qadr[f"{body}_slidey"]] = off
            qvel[self._vadr[f"{body}_slidex"]] = qvel[self._vadr[f"{body}_slidey"]] = 0.0
        self.u.set_state(qpos, qvel)
        self.target = d.xpos[self._goal][:2].copy()

    def step(self, action: np.ndarray) -> bool:
        """One env step of action (7,) in [-1, 1]; returns `success()` (Pusher never ends)."""
        import mujoco

        a = np.clip(np.asarray(action, np.float64).reshape(self.action_dim), -1.0, 1.0)
        self.u.do_simulation(a * self._ctrl, self.u.frame_skip)
        # mj_step leaves positions from before its last integration: recompute them, so that
        # frames, tokens and the success test see the state the step ended in
        mujoco.mj_forward(self.u.model, self.u.data)
        return self.success()

    def frame(self) -> np.ndarray:
        return np.ascontiguousarray(self.u.render(), np.uint8)

    def close(self) -> None:
        self.env.close()

    def next_goal(self, seed: int) -> None:
        """Move the goal disc to a new position in the band, at least GOAL_MIN_DISTANCE from
        the puck, keeping everything else."""
        rng = np.random.default_rng(seed)
        puck = self.u.data.xpos[self._puck][:2].copy()
        self._place(None, self._draw_xy(rng, away_from=puck))

    # ------------------------------------------------------------------ state
    def _slides(self, qpos: np.ndarray, body: str) -> np.ndarray:
        """(2,) the x, y slide offsets of `body` (obj | goal) in `qpos`."""
        return np.array([qpos[self._qadr[f"{body}_slidex"]], qpos[self._qadr[f"{body}_slidey"]]])

    def columns(self) -> dict[str, np.ndarray]:
        """The current state, 1-D float64: qpos (11), qvel (11), puck_pos (3), puck_rot (9),
        puck_size (2) radius and half-height, tip_pos (3), tip_rot (9)."""
        d = self.u.data
        cols = {
            "qpos": d.qpos,
            "qvel": d.qvel,
            "puck_pos": d.xpos[self._puck],
            "puck_rot": d.xmat[self._puck],
            "puck_size": self._puck_size,
            "tip_pos": d.xpos[self._tip],
            "tip_rot": d.xmat[self._tip],
        }
        return {k: np.array(v, np.float64).reshape(-1) for k, v in cols.items()}

    @classmethod
    def privileged_episode(cls, rows: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        """R recorded states (`columns()` each) -> obj_pos (R, K, 3), obj_rot (R, K, 9),
        ee_pos (R, 3), ee_rot (R, 9), ee_open (R, 1), slot_mask (K,), obj_geom (K, G),
        obj_extent (K, 3), qpos (R, 11), qvel (R, 11), sim_state (R, 22)."""
        c = {k: np.stack([np.asarray(r[k], np.float64).reshape(-1) for r in rows]) for k in rows[0]}
        r = len(rows)
        obj_pos = np.zeros((r, NUM_SLOTS, 3), np.float32)
        obj_rot = np.zeros((r, NUM_SLOTS, 9), np.float32)
        obj_pos[:, 0], obj_rot[:, 0] = c["puck_pos"], c["puck_rot"]
        slot_mask = np.zeros(NUM_SLOTS, bool)
        slot_mask[0] = True
        geom = np.zeros((NUM_SLOTS, GEOM_DIM), np.float32)
        extent = np.zeros((NUM_SLOTS, 3), np.float32)
        geom[0], extent[0] = puck_geometry(*map(float, c["puck_size"][0]))
        return {
            "obj_pos": obj_pos,
            "obj_rot": obj_rot,
            "ee_pos": c["tip_pos"].astype(np.float32),
            "ee_rot": c["tip_rot"].astype(np.float32),
            "ee_open": np.zeros((r, 1), np.float32),  # a fingertip does not open
            "slot_mask": slot_mask,
            "obj_geom": geom,
            "obj_extent": extent,
            "qpos": c["qpos"],
            "qvel": c["qvel"],
            "sim_state": np.concatenate([c["qpos"], c["qvel"]], -1),
        }

    def sim_state(self) -> np.ndarray:
        """(22,) float64: qpos | qvel."""
        return np.concatenate([self.u.data.qpos, self.u.data.qvel]).astype(np.float64)

    def restore(self, sim_state: np.ndarray) -> None:
        """Set qpos | qvel (22,); the goal `set_goal` set is kept."""
        m = self.u.model
        qpos, qvel = split_qpos_qvel(sim_state, m.nq, m.nv, self.name)
        self.u.set_state(qpos, qvel)

    def set_goal(self, sim_state: np.ndarray) -> None:
        """The goal becomes the puck position (xy) of the state `sim_state` (22,)."""
        m = self.u.model
        qpos = np.asarray(sim_state, np.float64).reshape(-1)[: m.nq]
        # the puck body hangs from the world unrotated: world xy = body offset + slides
        self.target = m.body_pos[self._puck][:2] + self._slides(qpos, "obj")

    def success(self) -> bool:
        """The puck's centre within the goal disc's radius of the goal (xy)."""
        return bool(
            np.linalg.norm(self.u.data.xpos[self._puck][:2] - self.target) < self.goal_radius
        )

    # ------------------------------------------------------------------ policies
    def make_policy(
        self, kind: str, rng: np.random.Generator, noise: float
    ) -> Callable[[], np.ndarray]:
        """`expert`: the scripted pusher (`_Pusher`) + N(0, noise^2) per action entry;
        `random`: uniform in [-1, 1]^7."""
        if kind == "random":
            return lambda: rng.uniform(-1.0, 1.0, self.action_dim)
        if kind != "expert":
            raise ValueError(f"pusher policies are {self.policies}, got {kind!r}")
        pusher = _Pusher(self)
        return lambda: np.clip(pusher() + rng.normal(0.0, noise, self.action_dim), -1.0, 1.0)


def _unit(angle: float) -> np.ndarray:
    return np.array([np.cos(angle), np.sin(angle)])


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance from point p to the segment a-b (2-D)."""
    ab = b - a
    t = np.clip((p - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


class _Pusher:
    """Scripted pusher: inverse kinematics to a fingertip waypoint, then joint-space PD.

    The fingertip body carries a scoop: a bar along its y axis (at its origin, the fingertip
    point) with two prongs along its x axis. Each step the pusher solves for the joint angles
    that put the fingertip at the waypoint with the bar horizontal and the prongs along the
    push direction (damped least squares on the positional and rotational Jacobians, warm
    started from the last solution, within the joint ranges), and drives the arm there with a
    joint-space PD (robust near the arm's singular, straight configurations, unlike a
    Jacobian-transpose force).

    Waypoints at the pushing height, recomputed every step from the live state: while the
    fingertip is not behind the puck on the goal line, go to the point `BEHIND` beyond the
    puck's rim on the far side from the goal, straight where the way is clear and around the
    puck (`AROUND`) where it is not; once there, push toward a point `LEAD` ahead of the puck
    along the line.
    """

    KP, KD = 25.0, 3.0
    """Joint stiffness (N m/rad) and damping (N m s/rad) toward the IK solution."""
    IK_ITERS, IK_DAMPING, IK_ROT = 8, 0.05, 0.3
    """IK steps per env step; damping (lambda) of the least squares; weight (m/rad) of the
    orientation error against the position error."""
    BEHIND, LEAD = 0.05, 0.15
    """m: clearance of the bar behind the puck's rim (beyond the bar's own radius BAR); push
    target ahead of the puck."""
    BAR = 0.02
    """m: radius of the scoop's capsules (pusher.xml)."""
    REACH = 0.06
    """m: the furthest setpoint ahead of the fingertip."""
    AROUND, STEP = 0.16, np.radians(45.0)
    """m: radius of the circle the fingertip goes around the puck on (puck 0.05 + half the bar
    0.1 + margin); rad: the angle it advances per waypoint."""
    FLOOR = 0.01
    """m: clearance of the bar above the table (the puck's bottom) while pushing."""
    ALIGN = 1.0
    """Fraction of the puck radius the fingertip may stray from the push line and still push."""

    def __init__(self, env: PusherEnv) -> None:
        import mujoco

        self.env = env
        m = env.u.model
        self.scratch = mujoco.MjData(m)  # IK runs here, never on the live simulation
        self.jacp, self.jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        self.arm = slice(0, env.action_dim)  # the arm's 7 joints come first in the tree
        self.lo, self.hi = m.jnt_range[self.arm, 0], m.jnt_range[self.arm, 1]
        self.q_des = env.u.data.qpos[self.arm].copy()
        self.pushing = False

    def _waypoint(self) -> tuple[np.ndarray, np.ndarray]:
        """(fingertip target (3,), push direction (2,)) from the live state."""
        env = self.env
        d = env.u.data
        radius, half_height = map(float, env._puck_size)
        puck, tip = d.xpos[env._puck], d.xpos[env._tip]
        line = env.target - puck[:2]
        u = line / max(np.linalg.norm(line), 1e-6)
        rel = tip[:2] - puck[:2]
        along = float(rel @ u)  # < 0: the fingertip is on the far side from the goal
        off_line = float(np.linalg.norm(rel - along * u))
        behind = puck[:2] - u * (radius + self.BAR + self.BEHIND)
        # the bar low on the puck's side: where it meets the rim higher up, the contact
        # pushes the puck down into the table instead of along it
        z = puck[2] - half_height + self.BAR + self.FLOOR
        # hysteresis: a push goes on while the fingertip stays within twice the tolerance
        align = self.ALIGN * radius * (2.0 if self.pushing else 1.0)
        self.pushing = along < -radius and off_line < align
        if self.pushing:
            return np.r_[puck[:2] + u * self.LEAD, z], u
        if _segment_distance(puck[:2], tip[:2], behind) > self.AROUND * 0.8:
            return np.r_[behind, z], u  # a clear path to the point behind the puck
        # around the puck on a circle, at most STEP radians at a time toward the behind side
        a_tip = np.arctan2(rel[1], rel[0])
        turn = (np.arctan2(-u[1], -u[0]) - a_tip + np.pi) % (2 * np.pi) - np.pi
        a = a_tip + np.clip(turn, -self.STEP, self.STEP)
        return np.r_[puck[:2] + self.AROUND * _unit(a), z], u

    def _ik(self, want: np.ndarray, u: np.ndarray) -> np.ndarray:
        import mujoco

        env, d = self.env, self.scratch
        m = env.u.model
        d.qpos[:] = env.u.data.qpos
        q = self.q_des.copy()
        for _ in range(self.IK_ITERS):
            d.qpos[self.arm] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)  # what mj_jacBody reads
            y = d.xmat[env._tip].reshape(3, 3)[:, 1]
            # the bar (y) level and across the push direction, whichever end is nearer
            across = np.r_[-u[1], u[0], 0.0]
            across = across if across @ y >= 0 else -across
            rot = np.cross(y, across)  # small-angle orientation error
            err = np.r_[want - d.xpos[env._tip], self.IK_ROT * rot]
            mujoco.mj_jacBody(m, d, self.jacp, self.jacr, env._tip)
            jac = np.vstack([self.jacp[:, self.arm], self.IK_ROT * self.jacr[:, self.arm]])
            step = jac.T @ np.linalg.solve(jac @ jac.T + self.IK_DAMPING**2 * np.eye(6), err)
            q = np.clip(q + step, self.lo, self.hi)
        self.q_des = q
        return q

    def __call__(self) -> np.ndarray:
        env = self.env
        d = env.u.data
        want, u = self._waypoint()
        # a setpoint at most REACH ahead: joint-space PD toward a far solution would swing the
        # fingertip off the straight line (up, over the puck) on the way
        tip = d.xpos[env._tip]
        step = want - tip
        want = tip + step * min(1.0, self.REACH / max(np.linalg.norm(step), 1e-9))
        q_des = self._ik(want, u)
        tau = self.KP * (q_des - d.qpos[self.arm]) - self.KD * d.qvel[self.arm]
        return np.clip(tau / env._ctrl, -1.0, 1.0)


JEPAX_SUITES = (
    SingleTaskSuite(
        name=PusherEnv.name,
        env_class=f"{__name__}:PusherEnv",
        label="Pusher",
        collect_defaults=CollectDefaults(
            policy="expert", noise=0.1, episode_steps=200, stop_on_success=False
        ),
    ),
)
"""The suite, registered by its line in `jepax.envs.suites.REGISTRY`; the defaults place its
rows after LeWM's four environments (`report_order` 10), key its episode seeds by the CRC-32
of its name and label its corpora `pusher`."""
