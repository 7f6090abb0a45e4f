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

try:  # registers HDF5's LZ4 / Blosc filters with h5py, for shards written with codec=lz4
    import hdf5plugin  # noqa: F401
except ImportError:  # gzip and raw shards need nothing
    pass
import numpy as np

from jepax.atomic import write_text_atomic
from jepax.data.batch import CHUNK_ACTION_DIM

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


PIXEL_CODECS = ("gzip", "lz4", "none")
"""Frame codecs of the corpus writer (``codec=``), all lossless, one frame per chunk:
``gzip`` (level 4, h5py's own filter, the default), ``lz4`` (HDF5's LZ4 filter through
``hdf5plugin``, the filter family LeWM's 0.0.x files use: several times faster to inflate, larger
files) and ``none`` (raw chunks). Each shard records its codec (attribute ``pixels_codec``); a
reader needs ``hdf5plugin`` installed for lz4 shards only."""


def pixel_filter(codec: str) -> dict:
    """``h5py.create_dataset`` keyword arguments of a frame codec.

    Raises:
        ValueError: unknown codec, or ``lz4`` without the hdf5plugin package.
    """
    if codec == "gzip":
        return {"compression": "gzip", "compression_opts": 4}
    if codec == "none":
        return {}
    if codec == "lz4":
        try:
            import hdf5plugin
        except ImportError:
            raise ValueError(
                "codec=lz4 needs the hdf5plugin package (`pip install hdf5plugin`, or the "
                "jepax[codecs] extra); or use codec=gzip"
            ) from None
        return dict(hdf5plugin.LZ4())
    raise ValueError(f"codec must be one of {', '.join(PIXEL_CODECS)}, got {codec!r}")


def write_shard(path: Path, episodes: list[dict], attrs: dict, codec: str = "gzip") -> None:
    """Write `episodes` (dicts of per-row and per-episode arrays) as one shard, atomically.

    Args:
        path: final shard path (`*.h5`); the data goes to `path + ".tmp"` first.
        episodes: each with the per-row columns (arrays of equal leading length R_e) and the
            per-episode columns except ep_len / ep_offset.
        attrs: shard attributes (see module docstring).
        codec: frame codec (``PIXEL_CODECS``).
    """
    pixel_kwargs = pixel_filter(codec)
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
                f.create_dataset(col, data=data, chunks=(1, *data.shape[1:]), **pixel_kwargs)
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
        for k, v in {**attrs, "pixels_codec": codec, "schema_version": SCHEMA_VERSION}.items():
            f.attrs[k] = v
    os.replace(tmp, path)


def validate_shard(path: Path) -> dict:
    """Open a shard and check schema, columns and row counts.

    Returns:
        dict with the shard's attributes, `rows`, `episodes`, the `ep_len` / `ep_offset`
        arrays, and `pixels_layout` / `action_layout`: (dtype, shape after the row axis).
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
        attrs.update(rows=n, episodes=len(lens), ep_len=lens, ep_offset=offs)
        attrs.update({f"{c}_layout": (f[c].dtype, f[c].shape[1:]) for c in ("pixels", "action")})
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


_OPENED: dict[tuple[str, int, int], dict] = {}


def open_corpus(corpus: str | Path) -> dict:
    """The manifest of `corpus`, after checking it against every shard: the one corpus check of
    every reader (training, latents, control, imagination, the action prior).

    Checked at open, cheaply (shard headers and per-episode arrays, no frames): each shard is a
    whole jepax shard (`validate_shard`); its row and episode counts are the manifest's; every
    episode's (offset, length) in the manifest is the shard's ``ep_offset`` / ``ep_len``;
    ``pixels`` is uint8 (N, S, S, 3) with S the manifest's image size; ``action`` is float with
    the manifest's action-chunk width; normalisation statistics are finite with std > 0.
    Values (actions, privileged columns) are checked where a reader loads them
    (`check_finite`). A corpus is checked once per process (until its manifest changes).

    Raises:
        CorpusError: naming the file, the dataset, the episode or row, and what was expected.
    """

    root = Path(corpus)
    manifest = read_manifest(root)
    st = (root / MANIFEST).stat()
    key = (str(root.resolve()), st.st_mtime_ns, st.st_size)
    if key in _OPENED:
        return _OPENED[key]
    mpath = root / MANIFEST
    for name in ("obj_mean", "obj_std", "ee_mean", "ee_std"):
        v = np.asarray(manifest["norm"].get(name, []), np.float64)
        if v.size == 0 or not np.all(np.isfinite(v)) or (name.endswith("std") and np.any(v <= 0)):
            raise CorpusError(
                f"{mpath}: norm.{name} must be finite{' and > 0' if name.endswith('std') else ''}"
                f" (found {v[~np.isfinite(v)][:3].tolist() or v[v <= 0][:3].tolist()})"
            )
    size = int(manifest["image_size"])
    chunk = int(manifest.get("action", {}).get("chunk_dim", CHUNK_ACTION_DIM))
    by_shard: dict[int, list[tuple[int, dict]]] = {}
    for i, e in enumerate(manifest["episodes"]):
        if not 0 <= e.get("shard", -1) < len(manifest["shards"]):
            raise CorpusError(
                f"{mpath}: episode {i} names shard {e.get('shard')}, which is not listed"
            )
        by_shard.setdefault(e["shard"], []).append((i, e))
    for si, entry in enumerate(manifest["shards"]):
        path = root / entry["file"]
        info = validate_shard(path)
        if info["rows"] != entry["rows"] or info["episodes"] != entry["episodes"]:
            raise CorpusError(
                f"{path}: {info['rows']} rows / {info['episodes']} episodes, the manifest "
                f"expects {entry['rows']} / {entry['episodes']} (re-run `jepax collect "
                f"out={root} stage=merge`)"
            )
        (px_dtype, px_shape), (act_dtype, act_shape) = info["pixels_layout"], info["action_layout"]
        if px_dtype != np.uint8 or px_shape != (size, size, 3):
            raise CorpusError(
                f"{path}: dataset 'pixels' is {px_dtype} {px_shape}, expected uint8 "
                f"({size}, {size}, 3) (the manifest's image_size)"
            )
        if act_dtype.kind != "f" or act_shape != (chunk,):
            raise CorpusError(
                f"{path}: dataset 'action' is {act_dtype} {act_shape}, expected float "
                f"({chunk},) (the manifest's action chunk width)"
            )
        lens, offs = info["ep_len"], info["ep_offset"]
        for i, e in by_shard.get(si, []):
            j = e.get("index", -1)
            if not 0 <= j < len(lens) or (offs[j], lens[j]) != (e["offset"], e["length"]):
                found = (int(offs[j]), int(lens[j])) if 0 <= j < len(lens) else "no such episode"
                raise CorpusError(
                    f"{path}: episode {i} (shard index {j}) has (offset, length) {found}, the "
                    f"manifest says ({e['offset']}, {e['length']})"
                )
    _OPENED[key] = manifest
    return manifest


def check_finite(
    path: str | Path, dataset: str, values: np.ndarray, first_row: int = 0, unit: str = "row"
) -> None:
    """CorpusError naming `path`, `dataset` and the first shard row (or episode, ``unit``) of
    `values` (its leading axis numbered from `first_row`) that holds NaN or inf."""
    values = np.asarray(values)
    if values.dtype.kind != "f":
        return
    finite = np.isfinite(values.reshape(len(values), -1)).all(axis=1)
    if not finite.all():
        row = int(np.argmin(finite))
        raise CorpusError(
            f"{path}: dataset {dataset!r} {unit} {first_row + row} is not finite "
            f"({values[row].reshape(-1)[~np.isfinite(values[row].reshape(-1))][:3].tolist()})"
        )


def write_json_atomic(path: Path, obj) -> None:
    """Write ``obj`` as JSON whole or not at all, safe beside another writer of ``path``."""
    write_text_atomic(path, json.dumps(obj, indent=1, default=json_default))


def json_default(o):
    """`json.dumps` default: NumPy arrays and scalars as lists and numbers."""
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
