"""`jepax import-lewm`: LeWM's HDF5 layouts (written here, small) -> a jepax corpus."""

from __future__ import annotations

import json

import h5py
import mujoco
import numpy as np
import pytest

from jepax.cli import main
from jepax.collect.lewm_import import (
    ImportLeWMConfig,
    LeWMImportError,
    import_lewm,
)
from jepax.data.corpus import read_manifest, validate_shard
from jepax.data.windows import WindowDataset
from jepax.state.schema import NUM_SLOTS, POS_SLICE, ROT_SLICE

ADIM = {"pusht": 2, "tworoom": 2, "cube": 5, "reacher": 2}
LENGTH = 23  # rows per source episode -> (23 - 1) // 5 + 1 = 5 jepax rows at frameskip 5
EPISODES = 4
SIZE = 16


def _rotz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def lewm_columns(env: str, n: int, rng: np.random.Generator, doors_vary=False) -> dict:
    """Random per-row state columns of `env` in the layout of LeWM's files (canonical names)."""
    cols: dict[str, np.ndarray] = {}
    if env == "pusht":
        agent = rng.uniform(50, 450, (n, 2))
        block = rng.uniform(100, 400, (n, 2))
        angle = rng.uniform(0, 2 * np.pi, (n, 1))
        vel = rng.normal(0, 10, (n, 2))
        cols["state"] = np.concatenate([agent, block, angle, vel], -1)
        cols["proprio"] = np.concatenate([agent, vel], -1)
        cols["pos_agent"] = agent
        cols["block_pose"] = np.concatenate([block, angle], -1)
        cols["terminated"] = np.zeros(n, bool)
    elif env == "tworoom":
        agent = rng.uniform(14, 210, (n, 2)).astype(np.float32)
        cols["pos_agent"] = agent
        cols["proprio"] = agent
        obs = np.zeros((n, 10), np.float32)
        obs[:, :2] = agent
        obs[:, 2:4] = rng.uniform(14, 210, 2)
        obs[:, 4:6] = (112.0, 49.0)
        if doors_vary:
            obs[:, 5] = rng.integers(20, 200, n // LENGTH + 1).repeat(LENGTH)[:n]
            obs[:, 6:8] = (112.0, 170.0)
        cols["observation"] = obs
    elif env == "cube":
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        block = rng.uniform([0.3, -0.2, 0.02], [0.55, 0.2, 0.2], (n, 3))
        ee = rng.uniform([0.3, -0.2, 0.05], [0.55, 0.2, 0.3], (n, 3))
        yaw = rng.uniform(-np.pi, np.pi, (n, 1))
        opening = rng.uniform(0, 1, (n, 1))
        cols["privileged/block_0_pos"] = block
        cols["privileged/block_0_quat"] = q
        cols["privileged/block_0_yaw"] = rng.uniform(-np.pi, np.pi, (n, 1))
        cols["proprio/effector_pos"] = ee
        cols["proprio/effector_yaw"] = yaw
        cols["proprio/gripper_opening"] = opening
        cols["qpos"] = rng.normal(size=(n, 14))
        cols["qvel"] = rng.normal(size=(n, 13))
        c, s = (0.425, 0.0, 0.0), 10.0
        cols["observation"] = np.concatenate(
            [
                rng.normal(size=(n, 12)),
                (ee - c) * s,
                np.cos(yaw),
                np.sin(yaw),
                opening * 3,
                np.zeros((n, 1)),
                (block - c) * s,
                q,
                np.zeros((n, 2)),
            ],
            -1,
        ).astype(np.float32)
        cols["success"] = np.zeros(n, bool)
    elif env == "reacher":
        qpos = np.stack([rng.uniform(-np.pi, np.pi, n), rng.uniform(-2.7, 2.7, n)], -1)
        elbow = 0.12 * np.stack([np.cos(qpos[:, 0]), np.sin(qpos[:, 0])], -1)
        a2 = qpos.sum(1)
        finger = elbow + 0.12 * np.stack([np.cos(a2), np.sin(a2)], -1)
        cols["qpos"] = qpos
        cols["qvel"] = rng.normal(size=(n, 2))
        cols["finger_pos"] = finger
        cols["target_pos"] = rng.uniform(-0.2, 0.2, (n, 2))
        cols["observation"] = np.concatenate(
            [qpos, cols["target_pos"] - finger, cols["qvel"]], -1
        ).astype(np.float32)
        cols["success"] = np.full(n, np.nan)
    return cols


def write_lewm(
    path,
    env: str,
    layout: str = "0.0.x",
    lengths=(LENGTH,) * EPISODES,
    seed: int = 0,
    drop: tuple[str, ...] = (),
    override: dict | None = None,
    first_nan: bool = False,
    doors_vary: bool = False,
):
    """A small file in LeWM's layout.

    layout "0.0.x" (World.record_dataset, the released files): '/' in keys becomes '_', the
    last action of each episode is NaN. "0.1.1" (World.collect + HDF5Writer): '/' keys are
    groups, (N, 1) columns squeezed to (N,), the last action wraps to the episode's first.
    first_nan: the other convention (row t holds the action that led into row t).
    Pixels encode the source row (value = row % 251) so frame alignment can be checked.
    """
    rng = np.random.default_rng(seed)
    lengths = np.asarray(lengths, np.int64)
    n = int(lengths.sum())
    offs = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    cols = lewm_columns(env, n, rng, doors_vary)
    action = rng.uniform(-1, 1, (n, ADIM[env])).astype(np.float32)
    for o, ln in zip(offs, lengths, strict=True):
        if first_nan:
            action[o] = np.nan
        elif layout == "0.0.x":
            action[o + ln - 1] = np.nan
        else:
            action[o + ln - 1] = action[o]
    cols["action"] = action
    cols["pixels"] = np.broadcast_to(
        (np.arange(n) % 251).astype(np.uint8)[:, None, None, None], (n, SIZE, SIZE, 3)
    ).copy()
    cols["step_idx"] = np.concatenate([np.arange(ln) for ln in lengths])
    cols.update(override or {})
    with h5py.File(path, "w") as f:
        for k, v in cols.items():
            if k in drop:
                continue
            v = np.asarray(v)
            if layout == "0.0.x":
                k = k.replace("/", "_")
            elif v.ndim == 2 and v.shape[1] == 1:
                v = v[:, 0]
            f.create_dataset(k, data=v, chunks=(1, *v.shape[1:]) if v.ndim == 4 else None)
        f.create_dataset("ep_len", data=lengths.astype(np.int32))
        f.create_dataset("ep_offset", data=offs.astype(np.int64))
    return cols, offs


def convert(tmp_path, env, name="c", **kw):
    cfg = ImportLeWMConfig(src=str(tmp_path / f"{env}.h5"), env=env, out=str(tmp_path / name), **kw)
    return import_lewm(cfg, log=lambda *_: None)


def shard(out):
    m = read_manifest(out)
    return h5py.File(out / m["shards"][0]["file"], "r")


@pytest.mark.parametrize(
    "env,layout",
    [("pusht", "0.0.x"), ("tworoom", "0.1.1"), ("cube", "0.1.1"), ("reacher", "0.0.x")],
)
def test_each_layout_converts_to_a_readable_corpus(tmp_path, env, layout):
    write_lewm(tmp_path / f"{env}.h5", env, layout)
    out = convert(tmp_path, env, image_size=8)
    m = read_manifest(out)
    assert m["configs"] == [f"lewm-{env}"] and m["image_size"] == 8
    assert m["counts"]["episodes"] == EPISODES and m["counts"]["rows"] == EPISODES * 5
    info = validate_shard(out / m["shards"][0]["file"])
    assert (info["action_dim"], info["frameskip"], info["chunk_action_dim"]) == (
        ADIM[env],
        5,
        5 * ADIM[env],
    )
    assert info["action_align"] == "from_row"
    # the manifest names the env and its action layout: `jepax control` and `jepax train` read it
    assert m["suite"] == env
    assert m["action"] == {"dim": ADIM[env], "frameskip": 5, "chunk_dim": 5 * ADIM[env]}
    ds = WindowDataset(out, "train", history=3)
    item = ds[0]
    assert item["pixels"].shape == (4, 8, 8, 3) and item["pixels"].dtype.is_floating_point is False
    assert item["action"].shape == (3, 5 * ADIM[env])
    assert item["obj_tokens"].shape == (4, NUM_SLOTS, 527) and item["ee_token"].shape == (4, 13)
    slots = {"pusht": 1, "tworoom": 0, "cube": 1, "reacher": 2}[env]
    assert int(item["slot_mask"].sum()) == slots
    assert np.isfinite(item["ee_token"].numpy()).all()
    assert np.isfinite(item["obj_tokens"].numpy()).all()


def test_frames_and_actions_follow_the_documented_alignment(tmp_path):
    lengths = (LENGTH, 21, 7)
    src, offs = write_lewm(tmp_path / "pusht.h5", "pusht", "0.1.1", lengths=lengths)
    out = convert(tmp_path, "pusht")
    with shard(out) as h:
        lens, hoffs = h["ep_len"][:], h["ep_offset"][:]
        assert list(lens) == [(n - 1) // 5 + 1 for n in lengths]  # 5, 5, 2
        for e, (o, n) in enumerate(zip(offs, lengths, strict=True)):
            rows = slice(hoffs[e], hoffs[e] + lens[e])
            pix, act = h["pixels"][rows], h["action"][rows]
            assert pix.shape[1:] == (SIZE, SIZE, 3)
            assert list(pix[:, 0, 0, 0]) == [(o + 5 * j) % 251 for j in range(lens[e])]
            for j in range(lens[e] - 1):  # row j: the 5 actions taken from source rows 5j..5j+4
                want = src["action"][o + 5 * j : o + 5 * j + 5].reshape(-1)
                np.testing.assert_array_equal(act[j], want)
            assert not act[-1].any(), "the last row of an episode has no action"
            # the wrapped last source action (layout 0.1.1) is never used
            assert n - 1 >= 5 * (lens[e] - 1)


def test_into_row_files_are_detected_and_shifted(tmp_path):
    src, offs = write_lewm(tmp_path / "tworoom.h5", "tworoom", first_nan=True)
    out = convert(tmp_path, "tworoom")
    with shard(out) as h:
        assert h.attrs["action_align"] == "into_row"
        np.testing.assert_array_equal(h["action"][0], src["action"][1:6].reshape(-1))


def test_pusht_block_pose_drives_slot_zero(tmp_path):
    src, offs = write_lewm(tmp_path / "pusht.h5", "pusht")
    out = convert(tmp_path, "pusht")
    with shard(out) as h:
        pos, rot = h["obj_pos"][:, 0], h["obj_rot"][:, 0].reshape(-1, 3, 3)
        ee = h["ee_pos"][:]
        ext, mask = h["obj_extent"][0, 0], h["slot_mask"][0]
        src_rows = np.concatenate([o + 5 * np.arange(5) for o in offs])
    state = src["state"][src_rows]
    for i, s in enumerate(state):
        np.testing.assert_allclose(rot[i], _rotz(s[4]), atol=1e-6)
        np.testing.assert_allclose(pos[i], [*s[2:4], 0] + _rotz(s[4]) @ [0, 60, 0], atol=1e-3)
        np.testing.assert_allclose(ee[i], [*s[0:2], 0], atol=1e-3)
    np.testing.assert_allclose(ext, [60, 60, 15])
    assert mask.tolist() == [True] + [False] * (NUM_SLOTS - 1)
    # the normalized window tokens decode back to the block's pose
    ds = WindowDataset(out, "train", history=1)
    item = ds[0]
    j, r = ds.index[0]
    e = ds.manifest["episodes"][ds.episode_ids[j]]
    row = e["offset"] + r
    tok = item["obj_tokens"][0, 0].numpy()
    raw_pos = tok[POS_SLICE] * ds.obj_std[POS_SLICE] + ds.obj_mean[POS_SLICE]
    raw_rot = tok[ROT_SLICE] * ds.obj_std[ROT_SLICE] + ds.obj_mean[ROT_SLICE]
    np.testing.assert_allclose(raw_pos, pos[row], atol=1e-2)
    np.testing.assert_allclose(raw_rot, rot[row].reshape(-1), atol=1e-4)


def test_pusht_pose_columns_alternative(tmp_path):
    """Without `state`, `pos_agent` + `block_pose` give the same tokens."""
    write_lewm(tmp_path / "pusht.h5", "pusht", seed=3)
    a = convert(tmp_path, "pusht", name="a")
    write_lewm(tmp_path / "pusht.h5", "pusht", seed=3, drop=("state",))
    b = convert(tmp_path, "pusht", name="b")
    with shard(a) as ha, shard(b) as hb:
        for col in ("obj_pos", "obj_rot", "ee_pos", "ee_rot", "qpos"):
            np.testing.assert_allclose(ha[col][:], hb[col][:], atol=1e-5)


@pytest.mark.parametrize("layout,drop", [("0.1.1", ()), ("0.0.x", ("privileged/block_0_quat",))])
def test_cube_slot_and_gripper(tmp_path, layout, drop):
    """Named columns (either spelling), or the 28-d observation when they are missing."""
    src, offs = write_lewm(tmp_path / "cube.h5", "cube", layout, drop=drop)
    out = convert(tmp_path, "cube")
    rows = np.concatenate([o + 5 * np.arange(5) for o in offs])
    with shard(out) as h:
        used = json.loads(h.attrs["source_columns"])
        assert ("observation" in used) == bool(drop)
        for i, r in enumerate(rows):
            want = np.zeros(9)
            mujoco.mju_quat2Mat(want, src["privileged/block_0_quat"][r])
            np.testing.assert_allclose(h["obj_rot"][i, 0], want, atol=1e-5)
            np.testing.assert_allclose(
                h["obj_pos"][i, 0], src["privileged/block_0_pos"][r], atol=1e-5
            )
            np.testing.assert_allclose(h["ee_pos"][i], src["proprio/effector_pos"][r], atol=1e-5)
            yaw = src["proprio/effector_yaw"][r, 0]
            np.testing.assert_allclose(h["ee_rot"][i].reshape(3, 3), _rotz(yaw), atol=1e-5)
            np.testing.assert_allclose(
                h["ee_open"][i], src["proprio/gripper_opening"][r], atol=1e-5
            )
        np.testing.assert_allclose(h["obj_extent"][0, 0], [0.02] * 3)
        assert h["qpos"].shape[1] == 14 and h["sim_state"].shape[1] == 27


def test_reacher_links_and_fingertip(tmp_path):
    src, offs = write_lewm(tmp_path / "reacher.h5", "reacher")
    out = convert(tmp_path, "reacher")
    rows = np.concatenate([o + 5 * np.arange(5) for o in offs])
    with shard(out) as h:
        q = src["qpos"][rows]
        np.testing.assert_allclose(h["ee_pos"][:, :2], src["finger_pos"][rows], atol=1e-5)
        for i in range(len(rows)):
            np.testing.assert_allclose(h["obj_rot"][i, 0].reshape(3, 3), _rotz(q[i, 0]), atol=1e-5)
            np.testing.assert_allclose(
                h["obj_rot"][i, 1].reshape(3, 3), _rotz(q[i].sum()), atol=1e-5
            )
            d = np.array([np.cos(q[i, 0]), np.sin(q[i, 0]), 0])
            np.testing.assert_allclose(h["obj_pos"][i, 0], 0.06 * d + [0, 0, 0.01], atol=1e-5)
        np.testing.assert_allclose(h["obj_extent"][0, :2], [[0.07, 0.01, 0.01], [0.06, 0.01, 0.01]])
        assert (h["subtask_success"][:] == -1).all(), "DMC success is NaN: unknown"


def test_tworoom_agent_and_varying_doors(tmp_path):
    src, offs = write_lewm(tmp_path / "tworoom.h5", "tworoom")
    out = convert(tmp_path, "tworoom", name="fixed")
    with shard(out) as h:
        assert not h["slot_mask"][:].any(), "fixed walls and doors get no slot"
        np.testing.assert_allclose(h["ee_pos"][0], [*src["pos_agent"][0], 0], atol=1e-4)
    src, offs = write_lewm(tmp_path / "tworoom.h5", "tworoom", doors_vary=True)
    out = convert(tmp_path, "tworoom", name="doors")
    with shard(out) as h:
        masks = h["slot_mask"][:]
        assert masks[:, :2].all() and not masks[:, 2:].any()
        np.testing.assert_allclose(h["obj_pos"][0, 0], [112, src["observation"][0, 5], 0])


# ------------------------------------------------------------------ bad input
def _err(tmp_path, env, match, **kw):
    with pytest.raises(LeWMImportError, match=match):
        convert(tmp_path, env, name=f"bad{np.random.randint(1 << 30)}", **kw)


def test_bad_files_raise_clear_errors(tmp_path):
    p = tmp_path / "cube.h5"
    write_lewm(p, "cube", drop=("privileged/block_0_quat", "observation"))
    _err(
        tmp_path,
        "cube",
        r"cube\.h5: missing column 'privileged/block_0_quat' / "
        r"'privileged_block_0_quat' \(cube orientation",
    )
    write_lewm(p, "cube", override={"action": np.zeros((EPISODES * LENGTH, 2), np.float32)})
    _err(tmp_path, "cube", r"column 'action' has shape \(92, 2\), expected \(N, 5\)")
    write_lewm(
        tmp_path / "pusht.h5",
        "pusht",
        override={"state": np.zeros((92, 6))},
        drop=("block_pose", "pos_agent"),
    )
    _err(tmp_path, "pusht", r"pusht\.h5: column 'state' has shape \(92, 6\), expected \(N, 7\)")
    pix = np.zeros((92, SIZE, SIZE, 3), np.float32)
    write_lewm(tmp_path / "pusht.h5", "pusht", override={"pixels": pix})
    _err(tmp_path, "pusht", r"column 'pixels' is float32 \(92, 16, 16, 3\), expected uint8")
    bad = np.random.default_rng(0).uniform(-1, 1, (92, 2)).astype(np.float32)
    bad[30] = np.nan
    write_lewm(tmp_path / "pusht.h5", "pusht", override={"action": bad})
    _err(tmp_path, "pusht", r"NaN actions at row 30")
    write_lewm(tmp_path / "reacher.h5", "reacher", override={"finger_pos": np.zeros((92, 2))})
    _err(tmp_path, "reacher", r"'finger_pos' differs from the DMC reacher kinematics")
    with pytest.raises(LeWMImportError, match="unknown env 'maze'"):
        import_lewm(ImportLeWMConfig(src=str(p), env="maze", out=str(tmp_path / "x")))
    with pytest.raises(LeWMImportError, match=r"nope\.h5: no such LeWM dataset file"):
        import_lewm(ImportLeWMConfig(src=str(tmp_path / "nope.h5"), env="cube", out="x"))
    with h5py.File(tmp_path / "empty.h5", "w") as f:
        f.create_dataset("pixels", data=np.zeros((1, 4, 4, 3), np.uint8))
    with pytest.raises(LeWMImportError, match=r"empty\.h5: no 'ep_len' column"):
        import_lewm(ImportLeWMConfig(src=str(tmp_path / "empty.h5"), env="cube", out="x"))


def test_refuses_to_mix_into_an_existing_corpus(tmp_path):
    write_lewm(tmp_path / "pusht.h5", "pusht")
    convert(tmp_path, "pusht")
    with pytest.raises(LeWMImportError, match="already holds shards"):
        convert(tmp_path, "pusht")


def test_cli(tmp_path, capsys):
    write_lewm(tmp_path / "reacher.h5", "reacher")
    out = tmp_path / "cli"
    main(
        [
            "import-lewm",
            f"src={tmp_path / 'reacher.h5'}",
            "env=reacher",
            f"out={out}",
            "frameskip=2",
            "max_episodes=3",
        ]
    )
    m = read_manifest(out)
    assert m["counts"]["episodes"] == 3 and m["counts"]["rows"] == 3 * 12
    assert "corpus written to" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="unknown env 'maze'"):
        main(["import-lewm", f"src={tmp_path / 'reacher.h5'}", "env=maze", f"out={out}2"])


def test_descriptors_have_the_documented_shapes():
    """The T's pooled SDF is negative in the bar and stem, positive in the empty corners."""
    from jepax.envs.lewm.mappings import capsule_geometry, pusht_tee_geometry

    g, half = pusht_tee_geometry()
    np.testing.assert_allclose(half, [60, 60, 15])
    grid = g.reshape(8, 8, 8)  # x-major cells over [-75, 75]^3; cell i centre = -65.6 + 18.75 i
    mid_z = 3
    assert grid[1, 1, mid_z] < 0 and grid[6, 1, mid_z] < 0, "bar: y in [-60, -30], |x| <= 60"
    assert grid[3, 6, mid_z] < 0 and grid[4, 6, mid_z] < 0, "stem: |x| <= 15, y up to 60"
    assert grid[0, 6, mid_z] > 0 and grid[7, 6, mid_z] > 0, "empty corners beside the stem"
    cap, half = capsule_geometry(0.12, 0.01)
    np.testing.assert_allclose(half, [0.07, 0.01, 0.01])
    cap = cap.reshape(8, 8, 8)  # thin: pooled cells are all positive, smallest on the axis
    assert cap[:, 3:5, 3:5].max() < cap[:, 0, 0].min()
