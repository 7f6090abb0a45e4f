"""The on-disk corpus: HDF5 shards plus `manifest.json`.

One shard holds the episodes of one (configuration, tier, part) job, so every column has one
shape per shard. Columns follow LeWM's dataset layout where one exists: per-row datasets are the
concatenation of all episodes' rows, and `ep_len` / `ep_offset` locate each episode.

Per-row datasets (N rows; K = NUM_SLOTS; S = image size):
    pixels     uint8   (N, S, S, 3)  chunked one frame per chunk, gzip-compressed
    action     float32 (N, 25)       the chunk of 5 env actions applied at the row (time-major,
                                     5-D each); zeros on each episode's last row
    obj_pos    float32 (N, K, 3)     object positions (zeros in unused slots)
    obj_rot    float32 (N, K, 9)     row-major rotation matrices
    ee_rot     float32 (N, 9)        hand rotation
    ee_pos     float32 (N, 3)        tool-centre position
    ee_open    float32 (N, 1)        finger opening (m)
    subtask    int8    (N,)          index into FAMILIES of the segment starting at the row
    qpos       float64 (N, nq)       simulator generalized positions
    qvel       float64 (N, nv)       simulator generalized velocities
    sim_state  float64 (N, ns)       full integration state + controller targets, for an exact
                                     restore with `TabletopEnv.set_state`
Per-episode datasets (E episodes):
    ep_len, ep_offset  int64 (E,)
    seed               int64 (E,)    the episode's RNG seed (the scenario is a function of it)
    success            bool  (E,)    all subtasks succeeded
    subtask_success    int8  (E, F)  1 / 0 per family, -1 where the configuration lacks it
    slot_mask          bool  (E, K)
    obj_geom           float32 (E, K, 512)  pooled SDF descriptors
    obj_extent         float32 (E, K, 3)    half-extents
    goal               string  (E,)  JSON of the scenario's goal quantities
Attributes: schema_version, config, group, tier, k, sigma_p, sigma_a, image_size, camera,
asset_names (JSON), families (JSON).

Shards are written under a temporary name and renamed when complete, so a shard that exists
under its final name is whole; `validate_shard` also detects truncated or foreign files.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np

SCHEMA_VERSION = 1
SHARD_SUFFIX = ".h5"
MANIFEST = "manifest.json"

ROW_COLUMNS = (
    "pixels",
    "action",
    "obj_pos",
    "obj_rot",
    "ee_rot",
    "ee_pos",
    "ee_open",
    "subtask",
    "qpos",
    "qvel",
    "sim_state",
)
EPISODE_COLUMNS = (
    "ep_len",
    "ep_offset",
    "seed",
    "success",
    "subtask_success",
    "slot_mask",
    "obj_geom",
    "obj_extent",
    "goal",
)
REQUIRED_ATTRS = ("schema_version", "config", "group", "tier", "image_size", "families")


class CorpusError(ValueError):
    """A corpus file is missing, truncated, of another schema, or lacks a column."""


def write_shard(path: Path, episodes: list[dict], attrs: dict) -> None:
    """Write `episodes` (dicts of per-row and per-episode arrays) as one shard, atomically.

    Args:
        path: final shard path (`*.h5`); the data goes to `path + ".tmp"` first.
        episodes: each with the per-row columns (arrays of equal leading length R_e) and the
            per-episode columns except ep_len / ep_offset.
        attrs: shard attributes (see module docstring).
    """
    if not episodes:
        raise ValueError(f"refusing to write an empty shard {path}")
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    lens = np.array([len(ep["action"]) for ep in episodes], np.int64)
    offsets = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)
    with h5py.File(tmp, "w") as f:
        for col in ROW_COLUMNS:
            data = np.concatenate([ep[col] for ep in episodes], axis=0)
            if col == "pixels":
                f.create_dataset(
                    col,
                    data=data,
                    chunks=(1, *data.shape[1:]),
                    compression="gzip",
                    compression_opts=4,
                )
            else:
                f.create_dataset(col, data=data)
        f.create_dataset("ep_len", data=lens)
        f.create_dataset("ep_offset", data=offsets)
        for col in EPISODE_COLUMNS[2:]:
            vals = [ep[col] for ep in episodes]
            if col == "goal":
                f.create_dataset(col, data=np.array(vals, dtype=h5py.string_dtype()))
            else:
                f.create_dataset(col, data=np.stack(vals))
        for k, v in {**attrs, "schema_version": SCHEMA_VERSION}.items():
            f.attrs[k] = v
    os.replace(tmp, path)


def validate_shard(path: Path) -> dict:
    """Open a shard and check schema, columns and row counts.

    Returns:
        dict with the shard's attributes, `rows` and `episodes`.
    Raises:
        CorpusError naming the file and what was expected.
    """
    path = Path(path)
    if not path.exists():
        raise CorpusError(f"{path}: shard file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise CorpusError(f"{path}: not a readable HDF5 shard (truncated or corrupt?): {e}") from e
    with f:
        attrs = {k: (v.item() if hasattr(v, "item") else v) for k, v in f.attrs.items()}
        missing_attrs = [a for a in REQUIRED_ATTRS if a not in attrs]
        if missing_attrs:
            raise CorpusError(f"{path}: missing shard attributes {missing_attrs}")
        if attrs["schema_version"] != SCHEMA_VERSION:
            raise CorpusError(
                f"{path}: schema_version {attrs['schema_version']}, this jepax "
                f"reads schema_version {SCHEMA_VERSION}"
            )
        missing = [c for c in ROW_COLUMNS + EPISODE_COLUMNS if c not in f]
        if missing:
            raise CorpusError(
                f"{path}: missing columns {missing}; expected {ROW_COLUMNS} and {EPISODE_COLUMNS}"
            )
        lens, offs = f["ep_len"][:], f["ep_offset"][:]
        n = int(lens.sum())
        if len(offs) != len(lens) or (len(offs) and (offs[-1] + lens[-1] != n)):
            raise CorpusError(f"{path}: ep_offset/ep_len disagree with each other")
        for c in ROW_COLUMNS:
            if f[c].shape[0] != n:
                raise CorpusError(
                    f"{path}: column {c!r} has {f[c].shape[0]} rows, ep_len sums to {n}"
                )
        try:  # reading the last frame touches the end of the file: catches truncation
            _ = f["pixels"][n - 1]
        except OSError as e:
            raise CorpusError(f"{path}: truncated: cannot read the last frame ({e})") from e
        attrs.update(rows=n, episodes=len(lens))
    return attrs


def read_manifest(corpus: Path) -> dict:
    """Load and check `manifest.json` of a corpus directory."""
    corpus = Path(corpus)
    p = corpus / MANIFEST
    if not p.exists():
        raise CorpusError(
            f"{corpus}: no {MANIFEST}; run `jepax collect` (its merge step writes it)"
        )
    try:
        m = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise CorpusError(f"{p}: not valid JSON: {e}") from e
    if m.get("schema_version") != SCHEMA_VERSION:
        raise CorpusError(
            f"{p}: schema_version {m.get('schema_version')}, expected {SCHEMA_VERSION}"
        )
    for key in ("configs", "episodes", "shards", "norm", "splits"):
        if key not in m:
            raise CorpusError(f"{p}: manifest lacks {key!r}")
    return m


def corpus_fingerprint(manifest: dict) -> str:
    """A short hash of what makes a corpus this corpus: suite, configurations, tiers, image
    size, action layout, schema, every episode's (configuration, tier, seed, length, split)
    and the shards' noise settings. Two collections with the same settings give the same
    fingerprint (collection is deterministic); a moved corpus keeps it."""
    import hashlib

    identity = {
        "schema_version": manifest.get("schema_version"),
        "suite": manifest.get("suite", "tabletop"),
        "configs": manifest.get("configs"),
        "tiers": manifest.get("tiers"),
        "image_size": manifest.get("image_size"),
        "action": manifest.get("action"),
        "episodes": [
            [e.get("config"), e.get("tier"), e.get("seed"), e.get("length"), e.get("split")]
            for e in manifest["episodes"]
        ],
        "noise": [
            [s.get("config"), s.get("tier"), s.get("k"), s.get("sigma_p"), s.get("sigma_a")]
            for s in manifest["shards"]
        ],
    }
    blob = json.dumps(identity, sort_keys=True, default=_json_default).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def write_json_atomic(path: Path, obj) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=_json_default))
    os.replace(tmp, path)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serializable: {type(o)}")


def iter_episodes(corpus: Path, manifest: dict, ids):
    """Yield (episode id, open shard file, row slice) for episodes `ids`, one shard at a time.

    Episodes are grouped by shard (each shard is opened once) and yielded in shard order, then
    in the order given within a shard.
    """
    import h5py

    by_shard: dict[int, list[int]] = {}
    for i in ids:
        by_shard.setdefault(manifest["episodes"][i]["shard"], []).append(i)
    for si in sorted(by_shard):
        with h5py.File(Path(corpus) / manifest["shards"][si]["file"], "r") as h:
            for i in by_shard[si]:
                e = manifest["episodes"][i]
                yield i, h, slice(e["offset"], e["offset"] + e["length"])
