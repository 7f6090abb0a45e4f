"""Import LeWM's released HDF5 datasets into a jepax corpus (`jepax import-lewm`).

    jepax import-lewm src=pusht_expert_train.h5 env=pusht out=data/lewm-pusht
    jepax import-lewm src=tworoom.h5 env=tworoom out=data/lewm-tworoom image_size=64
    jepax import-lewm src=ogbench/cube_single_expert.h5 env=cube out=data/lewm-cube
    jepax import-lewm src=dmc/reacher_random.h5 env=reacher out=data/lewm-reacher

The result is an ordinary jepax corpus (shards written by `jepax.data.corpus.write_shard`; the
manifest, episode-level splits and training-split normalization by `jepax.collect.merge`), so
every probe, training and planning tool reads it unchanged.

The source layout (what LeWM's files hold)
------------------------------------------
Read from stable-worldmodel's writers: `stable_worldmodel/world.py::World.record_dataset`,
`_init_h5_datasets`, `_handle_done_ep`, `_write_episode` (git tags 0.0.4 / 0.0.5, Feb 2026, the
writer of LeWM's released files), `stable_worldmodel/world/world.py::World.collect` and
`data/formats/hdf5.py::HDF5Writer` / `HDF5Dataset` (0.1.1, the PyPI wheel), the env files
`envs/pusht/env.py`, `envs/two_room/env.py` + `legacy_env.py`, `envs/ogbench/cube_env.py`
(+ ogbench 1.2.2 `manipspace/envs/manipspace_env.py::compute_ob_info`,
`manipspace/descriptions/cube.xml`), `envs/dmcontrol/dmcontrol.py` + `reacher.py`
(+ dm_control 1.0.52 `suite/reacher.xml`), the wrapper `wrapper/default.py::EverythingToInfoWrapper`
(every observation and info key becomes a column; `action` and `step_idx` are added), and
LeWM's `config/train/data/{pusht,tworoom,ogb,dmc}.yaml` and `train.py` (lucas-maes/le-wm).

One file; every per-row column is the concatenation of all episodes' rows, located by
`ep_len` (int32, E) and `ep_offset` (int64, E). Common columns:
    pixels   uint8   (N, H, W, 3)  RGB (224 px in LeWM's files)
    action   float32 (N, A)        the env action; see "Action alignment" below
    step_idx, reward, terminated, truncated, id; 0.0.x files also `ep_idx` (int32, N)
0.0.x compresses every column of >= 2 dims (frames and state vectors) with Blosc-lz4
(`hdf5plugin.Blosc`), so reading them needs `pip install hdf5plugin` (imported when present).
Keys containing '/' (ogbench's `privileged/...`, `proprio/...`) are stored as
`privileged_block_0_pos` by 0.0.x (the writer replaces '/' by '_') and as HDF5 groups
(`privileged/block_0_pos`) by 0.1.1's HDF5Writer; the reader accepts both spellings.
Columns of shape (N, 1) may be squeezed to (N,) by 0.1.1's `World.collect`; both are accepted.

Per environment (the columns this importer reads; any others are ignored):
    pusht    `state` float64 (N, 7) = agent xy, block xy, block angle, agent vxy, in the
             512 x 512 px pymunk window; or `pos_agent` (N, 2) + `block_pose` (N, 3)
             (`proprio` (N, 4) = agent xy + vxy is not needed). Action Box(-1,1,2): relative
             PD target (x 100 px).
    tworoom  `pos_agent` (N, 2) (legacy env) or `proprio` (N, 2) = agent xy in the 224 px frame;
             `observation` float32 (N, 10) = agent xy, target xy, 3 door centres (0 where a
             door is absent) when recorded with the current `TwoRoomEnv`. Action Box(-1,1,2).
    cube     `privileged[/_]block_0_pos` (N, 3) m, `privileged[/_]block_0_quat` (N, 4) wxyz,
             `proprio[/_]effector_pos` (N, 3), `proprio[/_]effector_yaw` (N, 1),
             `proprio[/_]gripper_opening` (N, 1) in [0, 1] (= finger joint qpos / 0.8),
             `qpos`, `qvel` (full simulator state). Without the privileged/proprio columns,
             the 28-d `observation` (ob_type='states': joints, effector (pos - [0.425, 0, 0]) * 10,
             cos/sin yaw, opening * 3, contact, cube pos (same scaling), quat, cos/sin yaw).
             Action Box(-1,1,5) = dxyz, dyaw, dgripper.
    reacher  `qpos` float64 (N, 2) = shoulder, wrist angles; `qvel` (N, 2); `finger_pos`,
             `target_pos` (N, 2); or `observation` float32 (N, 6) = qpos, finger-to-target,
             qvel. Action Box(-1,1,2) float64 (the env repeats each action twice).

Action alignment. Both writers store at row t the action taken *from* row t's state (the
observation-action pair (o_t, a_t)); the last row of an episode has no successor, and its
action is NaN in 0.0.x files (the reset row's NaN action is rotated to the end) and the
episode's first action in 0.1.1 files (0.1.1 drops the reset frame and rotates the first
action to the end). Either way the importer ignores the last row's action. LeWM's `train.py`
replaces NaN actions by 0 for the same reason. With `action_align=auto` a file whose every
episode starts with a NaN action and ends with a finite one is read as the other convention
(row t holds the action that led *into* row t, i.e. shifted by one); NaNs anywhere else are
an error. `action_align=from_row|into_row` forces one of them.

The conversion
--------------
Rows. LeWM trains and plans with frameskip 5 (`config/train/data/*.yaml`, eval action_block 5):
one model step is 5 env steps and the action encoder sees the 5 env actions of the step,
concatenated (`HDF5Dataset` reshapes `action[start:start + 5 * T]` to (T, 5 * A), time-major).
A jepax row is one model step, so the importer keeps every `frameskip`-th source row
(rows 0, f, 2f, ... of each episode, M = (L - 1) // f + 1 rows) and stores as the row's
`action` the f source actions that lead from it to the next kept row, time-major:
`action[j] = concat(a[j*f], ..., a[j*f + f - 1])`, zeros on each episode's last row (jepax's
convention). Source rows after the last kept row are dropped.

Action width. jepax's tabletop chunk is 5 x 5 = 25 (`jepax.data.batch.CHUNK_ACTION_DIM`).
These envs have native action dims 2 (Push-T, Two-Room, Reacher) and 5 (Cube); the importer
stores the native actions unpadded, so the row width is `frameskip * action_dim` (10, 10, 25,
10 by default) and is recorded in the shard attributes `action_dim`, `frameskip` and
`chunk_action_dim`. This is exactly LeWM's `action_encoder.input_dim` (frameskip x action dim),
so LeWM's released checkpoints load and plan on the imported corpus. `WindowDataset` reads
actions of any width (it slices `action[r:r + H]` and never checks the width); models must be
built with the matching `model.action_dim` (e.g. `jepax train ... model.action_dim=10`);
consumers that require 25 (the z-CEM action VAE) reject such a corpus with a clear error.

Frames: validated as uint8 (N, S, S, 3); with `image_size` set, resized (area interpolation)
to image_size x image_size; without it kept at the source size.

Privileged state: the per-environment mappings of `jepax.envs.lewm.mappings` (`MAPPINGS`),
which the live envs use too.

Corpus labels: configuration `lewm-<env>`, group `lewm`, tier `expert` (Push-T, Two-Room, Cube)
or `random` (Reacher) unless `tier=` is given, family `<env>` (subtask 0 on every row),
success = any `success` / `terminated` flag of the episode (-1 in `subtask_success` where the
file has neither), seed = the episode's index in the source file.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from jepax.collect.merge import merge
from jepax.data.corpus import SHARD_SUFFIX, write_shard
from jepax.dirkind import check_kind, claim_dir
from jepax.envs.lewm.base import resize_frames
from jepax.envs.lewm.mappings import MAPPINGS, LeWMImportError

try:  # LeWM's 0.0.x files compress frames with Blosc, whose HDF5 filter lives in hdf5plugin
    import hdf5plugin  # noqa: F401
except ImportError:  # pragma: no cover - optional
    hdf5plugin = None

ENVS = ("pusht", "tworoom", "cube", "reacher")
ACTION_DIMS = {"pusht": 2, "tworoom": 2, "cube": 5, "reacher": 2}
DEFAULT_TIERS = {"pusht": "expert", "tworoom": "expert", "cube": "expert", "reacher": "random"}
ALIGNMENTS = ("auto", "from_row", "into_row")

_STATIC = ("slot_mask", "obj_geom", "obj_extent")
"""Per-episode (not per-row) outputs of `EnvMapping.episode`."""
FRAME_BUDGET_BYTES = 256 * 1024 * 1024
"""Frames held in memory per output shard (sets the episodes per shard)."""


@dataclass
class ImportLeWMConfig:
    """`jepax import-lewm src=<file.h5> env=<pusht|tworoom|cube|reacher> out=<corpus dir>`."""

    src: str | None = None
    """LeWM HDF5 file (e.g. pusht_expert_train.h5, tworoom.h5, ogbench/cube_single_expert.h5)."""
    env: str | None = None
    """pusht | tworoom | cube | reacher: which column mapping to apply."""
    out: str | None = None
    """Corpus directory to create (default: a new directory under runs/)."""
    frameskip: int = 5
    """Source rows per jepax row (LeWM's frameskip / action block); actions are chunked."""
    image_size: int | None = None
    """Resize frames to this size (default: keep the source size)."""
    tier: str | None = None
    """Tier label (default: expert, or random for reacher)."""
    max_episodes: int | None = None
    """Import only the first this many episodes of the file."""
    action_align: str = "auto"
    """auto | from_row | into_row (see the module docstring)."""
    split: list[float] = field(default_factory=lambda: [0.8, 0.1, 0.1])
    """Train / val / test fractions of episodes (drawn by `merge`)."""
    seed: int = 0
    """Seed of the episode split."""


# ------------------------------------------------------------------ source file access
class Source:
    """A LeWM HDF5 file: column lookup across both writers' key spellings, with checks."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise LeWMImportError(f"{self.path}: no such LeWM dataset file")
        try:
            self.f = h5py.File(self.path, "r")
        except OSError as e:
            raise LeWMImportError(f"{self.path}: not a readable HDF5 file: {e}") from e
        for col in ("ep_len", "ep_offset"):
            if col not in self.f:
                raise LeWMImportError(
                    f"{self.path}: no {col!r} column; a LeWM / stable-worldmodel dataset has "
                    "per-episode 'ep_len' and 'ep_offset'"
                )
        self.lens = np.asarray(self.f["ep_len"][:], np.int64).reshape(-1)
        self.offs = np.asarray(self.f["ep_offset"][:], np.int64).reshape(-1)
        if len(self.lens) != len(self.offs) or len(self.lens) == 0:
            raise LeWMImportError(
                f"{self.path}: 'ep_len' ({len(self.lens)}) and 'ep_offset' ({len(self.offs)}) "
                "must be equally long and non-empty"
            )
        self.rows = int((self.offs + self.lens).max())
        if np.any(self.lens < 0) or np.any(self.offs < 0):
            raise LeWMImportError(f"{self.path}: negative 'ep_len' / 'ep_offset' entries")

    def close(self) -> None:
        self.f.close()

    def find(self, name: str) -> str | None:
        """The stored key of column `name` ('a/b' also matches the 0.0.x spelling 'a_b')."""
        for key in (name, name.replace("/", "_")):
            obj = self.f.get(key)
            if isinstance(obj, h5py.Dataset):
                return key
        return None

    def has(self, name: str, width: int | None = None) -> bool:
        key = self.find(name)
        if key is None:
            return False
        return width is None or self._width(self.f[key]) == width

    @staticmethod
    def _width(ds: h5py.Dataset) -> int:
        return 1 if ds.ndim == 1 else int(np.prod(ds.shape[1:]))

    def column(self, name: str, width: int | None, what: str) -> str:
        """Check that column `name` exists with `width` values per row; return its key."""
        key = self.find(name)
        if key is None:
            spellings = sorted({name, name.replace("/", "_")})
            raise LeWMImportError(
                f"{self.path}: missing column {' / '.join(map(repr, spellings))} ({what}); "
                f"the file has {sorted(self.keys())}"
            )
        ds = self.f[key]
        if ds.shape[0] < self.rows:
            raise LeWMImportError(
                f"{self.path}: column {key!r} has {ds.shape[0]} rows, ep_offset + ep_len "
                f"reaches {self.rows}"
            )
        if width is not None and (ds.ndim > 2 or self._width(ds) != width):
            raise LeWMImportError(
                f"{self.path}: column {key!r} has shape {ds.shape}, expected (N, {width}) ({what})"
            )
        return key

    def keys(self) -> list[str]:
        out: list[str] = []
        self.f.visit(lambda k: out.append(k) if isinstance(self.f[k], h5py.Dataset) else None)
        return out

    def read(self, key: str, start: int, stop: int, step: int = 1) -> np.ndarray:
        try:
            a = self.f[key][start:stop:step]
        except OSError as e:
            hint = (
                " (the data uses an HDF5 compression filter that is not registered: "
                "`pip install hdf5plugin`, which LeWM's Blosc-compressed files need)"
                if hdf5plugin is None
                else ""
            )
            raise LeWMImportError(f"{self.path}: cannot read column {key!r}: {e}{hint}") from e
        return a.reshape(len(a), -1) if a.ndim == 1 else a


# ------------------------------------------------------------------ actions
def detect_alignment(src: Source, key: str, episodes: np.ndarray) -> str:
    """'from_row' or 'into_row' from the NaN pattern of the action column (module docstring)."""
    acts = src.read(key, 0, src.rows)
    nan = np.isnan(acts).any(axis=1)
    first = np.array([nan[src.offs[e]] for e in episodes if src.lens[e] > 0])
    last = np.array([nan[src.offs[e] + src.lens[e] - 1] for e in episodes if src.lens[e] > 0])
    inner = np.zeros_like(nan)
    for e in episodes:
        if src.lens[e] > 2:
            inner[src.offs[e] + 1 : src.offs[e] + src.lens[e] - 1] = True
    bad_inner = np.flatnonzero(inner & nan)
    if len(bad_inner) == 0 and not first.any():
        return "from_row"
    if len(bad_inner) == 0 and first.all() and not last.any():
        return "into_row"
    where = bad_inner[0] if len(bad_inner) else int(src.offs[episodes[np.argmax(first)]])
    raise LeWMImportError(
        f"{src.path}: column {key!r} has NaN actions at row {where} (and "
        f"{int(nan.sum()) - 1} more) that fit neither convention: NaN only on episodes' last "
        "rows (row t holds the action taken from row t) or on every episode's first row "
        "(row t holds the action that led into row t); pass action_align=from_row|into_row "
        "to force one"
    )


def successor_actions(a: np.ndarray, align: str) -> np.ndarray:
    """Source actions (L, A) of one episode -> the L - 1 actions taken from rows 0 .. L - 2."""
    return a[1:] if align == "into_row" else a[:-1]


def chunk_actions(valid: np.ndarray, f: int) -> np.ndarray:
    """The L - 1 actions of an episode -> jepax rows (M, f * A), M = (L - 1) // f + 1.

    Row j holds the f actions taken from source rows j f .. j f + f - 1, time-major (the
    actions leading from kept row j to kept row j + 1); the last row is zeros.
    """
    m = len(valid) // f + 1
    out = np.zeros((m, f * valid.shape[1]), np.float32)
    out[:-1] = valid[: (m - 1) * f].reshape(m - 1, f * valid.shape[1])
    return out


# ------------------------------------------------------------------ conversion
def shard_attrs(
    env: str,
    tier: str,
    image_size: int,
    frameskip: int,
    align: str,
    sigma_a: float = 0.0,
    action_dim: int | None = None,
    config: str | None = None,
    group: str = "lewm",
    **extra,
) -> dict:
    """Shard attributes of a single-task corpus (imported or collected): the labels
    (configuration `config`, default `lewm-<env>`; group `group`; family `<env>`) and the
    action layout (`action_dim`, default LeWM's for `env`) that `jepax.collect.merge` copies into
    the manifest; `extra` adds source-specific attributes."""
    adim = ACTION_DIMS[env] if action_dim is None else int(action_dim)
    return {
        "config": config or f"lewm-{env}",
        "group": group,
        "tier": tier,
        "k": 0.0,
        "sigma_p": 0.0,
        "sigma_a": float(sigma_a),
        "image_size": int(image_size),
        "camera": "lewm",
        "families": json.dumps([env]),
        "env": env,
        "action_dim": adim,
        "frameskip": int(frameskip),
        "chunk_action_dim": int(frameskip) * adim,
        "action_align": align,
        **extra,
    }


def episode_record(
    state: dict[str, np.ndarray],
    frames: np.ndarray,
    chunks: np.ndarray,
    seed: int,
    success: bool | None,
    goal: dict,
) -> dict:
    """One episode in `corpus.write_shard`'s form, from a mapping's output.

    Args:
        state: `EnvMapping.episode` output cut to the M kept rows.
        frames: (M, S, S, 3) uint8.
        chunks: (M, f * A) float32 action chunks (zeros on the last row).
        success: the episode's success, None where unknown (-1 in `subtask_success`).
        goal: JSON-able description stored in the `goal` column.
    """
    m = len(chunks)
    return {
        "pixels": frames,
        "action": chunks,
        **{k: state[k] for k in ("obj_pos", "obj_rot", "ee_rot", "ee_pos", "ee_open")},
        "subtask": np.zeros(m, np.int8),
        "qpos": state["qpos"].astype(np.float64),
        "qvel": state["qvel"].astype(np.float64),
        "sim_state": state["sim_state"].astype(np.float64),
        "seed": int(seed),
        "success": bool(success),
        "subtask_success": np.array([-1 if success is None else int(success)], np.int8),
        "slot_mask": state["slot_mask"],
        "obj_geom": state["obj_geom"],
        "obj_extent": state["obj_extent"],
        "goal": json.dumps(goal),
    }


def import_lewm(cfg: ImportLeWMConfig, log=print) -> Path:
    """Convert `cfg.src` into a jepax corpus at `cfg.out`; return the corpus directory."""
    t0 = time.time()
    if cfg.env not in ENVS:
        raise LeWMImportError(f"unknown env {cfg.env!r}; env must be one of {', '.join(ENVS)}")
    if cfg.src is None:
        raise LeWMImportError("import-lewm needs src=<LeWM .h5 file>")
    if cfg.out is None:
        raise LeWMImportError("import-lewm needs out=<corpus dir>")
    if cfg.frameskip < 1:
        raise LeWMImportError(f"frameskip must be >= 1, got {cfg.frameskip}")
    if cfg.action_align not in ALIGNMENTS:
        raise LeWMImportError(f"action_align must be one of {ALIGNMENTS}, got {cfg.action_align!r}")
    if cfg.image_size is not None and cfg.image_size < 1:
        raise LeWMImportError(f"image_size must be positive, got {cfg.image_size}")
    out = Path(cfg.out)
    check_kind(out, "corpus", "jepax import-lewm")  # never into a run or an experiment
    shard_dir = out / "shards"
    if any(shard_dir.glob(f"*{SHARD_SUFFIX}")):
        raise LeWMImportError(
            f"{shard_dir}: already holds shards; import into a new out= directory"
        )
    f, env = cfg.frameskip, cfg.env
    src = Source(cfg.src)
    try:
        pix_key = src.column("pixels", None, "RGB frames, uint8 (N, H, W, 3)")
        pix = src.f[pix_key]
        if pix.dtype != np.uint8 or pix.ndim != 4 or pix.shape[-1] != 3:
            raise LeWMImportError(
                f"{src.path}: column {pix_key!r} is {pix.dtype} {pix.shape}, expected uint8 "
                "(N, H, W, 3) RGB frames"
            )
        if pix.shape[1] != pix.shape[2]:
            raise LeWMImportError(
                f"{src.path}: column {pix_key!r} has {pix.shape[1]}x{pix.shape[2]} frames; "
                "jepax corpora hold square frames"
            )
        size = int(cfg.image_size or pix.shape[1])
        adim = ACTION_DIMS[env]
        act_key = src.column("action", adim, f"{env} action ({adim}-d env action per row)")
        mapping = MAPPINGS[env](src)
        episodes = np.arange(len(src.lens))
        if cfg.max_episodes is not None:
            episodes = episodes[: cfg.max_episodes]
        align = cfg.action_align
        if align == "auto":
            align = detect_alignment(src, act_key, episodes)
        succ_key = next((k for k in ("success", "terminated") if src.has(k)), None)
        tier = cfg.tier or DEFAULT_TIERS[env]
        config = f"lewm-{env}"
        attrs = shard_attrs(
            env,
            tier,
            size,
            f,
            align,
            asset_names=json.dumps(mapping.asset_names()),
            source=str(src.path.resolve()),
            source_columns=json.dumps({"pixels": pix_key, "action": act_key, **mapping.keys}),
            source_image_size=int(pix.shape[1]),
        )
        frame_bytes = size * size * 3
        per_shard_rows = max(1, FRAME_BUDGET_BYTES // frame_bytes)
        claim_dir(out, "corpus", "jepax import-lewm")
        shard_dir.mkdir(parents=True, exist_ok=True)
        for stale in shard_dir.glob("*.tmp"):
            stale.unlink()
        batch: list[dict] = []
        part = rows_out = skipped = 0

        def flush():
            nonlocal batch, part
            if batch:
                write_shard(shard_dir / f"{config}__{tier}__{part:04d}{SHARD_SUFFIX}", batch, attrs)
                part += 1
                batch = []

        from tqdm import tqdm

        for e in tqdm(episodes, unit="ep", desc="import-lewm", mininterval=2.0):
            o, n = int(src.offs[e]), int(src.lens[e])
            m = (n - 1) // f + 1 if n else 0
            if m < 2:
                skipped += 1
                continue
            chunks = chunk_actions(successor_actions(src.read(act_key, o, o + n), align), f)
            if not np.all(np.isfinite(chunks)):
                bad = int(np.flatnonzero(~np.isfinite(chunks).all(1))[0])
                raise LeWMImportError(
                    f"{src.path}: column {act_key!r}: non-finite action in episode {e} within "
                    f"model row {bad} (source rows {o + bad * f}..{o + bad * f + f - 1})"
                )
            frames = src.read(pix_key, o, o + (m - 1) * f + 1, f)
            state = {k: (v if k in _STATIC else v[:m]) for k, v in mapping.episode(e, f).items()}
            success, known = _episode_success(src, succ_key, o, n)
            batch.append(
                episode_record(
                    state,
                    resize_frames(frames, size),
                    chunks,
                    seed=int(e),
                    success=success if known else None,
                    goal={"source_episode": int(e)},
                )
            )
            rows_out += m
            if sum(len(b["action"]) for b in batch) >= per_shard_rows:
                flush()
        flush()
    finally:
        src.close()
    if part == 0:
        raise LeWMImportError(
            f"{cfg.src}: no episode has at least 2 rows at frameskip {f}; nothing imported"
        )
    log(
        f"import-lewm: {len(episodes) - skipped} episodes ({skipped} too short skipped), "
        f"{rows_out} rows at frameskip {f}, action width {f * adim} "
        f"({f} x {adim}-d, alignment {align}) in {part} shard(s), {time.time() - t0:.1f}s"
    )
    merge(out, split_fractions=tuple(cfg.split), seed=cfg.seed, log=log)
    return out


def _episode_success(src: Source, key: str | None, o: int, n: int) -> tuple[bool, bool]:
    if key is None:
        return False, False
    v = src.read(key, o, o + n).astype(np.float64)
    if not np.isfinite(v).any():
        return False, False  # e.g. DMC's success is NaN
    return bool(np.nan_to_num(v).any()), True
