"""The window reader used by training and evaluation.

A window is `history` consecutive rows plus the next one (T = history + 1), the `history`
action chunks that connect them, and the privileged tokens of every row, normalized with the
manifest's training-split statistics. Windows never cross an episode (hence never a split).
Items are the dicts documented in `jepax.data.batch`.

Privileged columns (small) are loaded into memory once; frames are read lazily from the shards,
with one HDF5 handle per process (safe with DataLoader workers).
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from jepax.data.batch import PRIVILEGED_KEYS
from jepax.data.corpus import CorpusError, check_finite, open_corpus
from jepax.state.schema import NUM_SLOTS, OBJ_TOKEN_DIM, POSE_SLICE, POSE_TARGET_DIM

_PRIV_COLUMNS = ("obj_pos", "obj_rot", "ee_rot", "ee_pos", "ee_open", "action", "subtask")


def derangement(n: int, rng: np.random.Generator) -> np.ndarray:
    """A uniformly random permutation of range(n) with no fixed point (n >= 2)."""
    if n < 2:
        raise ValueError(f"a derangement needs at least 2 episodes, got {n}")
    while True:
        p = rng.permutation(n)
        if not np.any(p == np.arange(n)):
            return p


SOURCE_DATASETS = {
    "action": ("action",),
    "obj_tokens": ("obj_geom", "obj_extent", "obj_rot", "obj_pos"),
    "ee_token": ("ee_rot", "ee_pos", "ee_open"),
    "pose_target": ("obj_rot", "obj_pos", "ee_rot", "ee_pos", "ee_open"),
    "pixels": ("pixels",),
}
"""The shard datasets each batch input is built from (for error messages)."""


def nonfinite_input(batch: dict, dataset: Dataset | None = None) -> str | None:
    """The first non-finite float input of a collated batch, in words, or None.

    Names the batch key, the window, and (when `dataset` is a `WindowDataset`) the corpus
    episode, its shard file and the shard rows the window was read from.
    """
    for key, value in batch.items():
        if not torch.is_tensor(value) or not value.is_floating_point():
            continue
        bad = ~torch.isfinite(value.reshape(len(value), -1)).all(dim=1)
        if not bool(bad.any()):
            continue
        b = int(bad.nonzero()[0, 0])
        where = f"input {key!r} of window {b} in the batch"
        if key in SOURCE_DATASETS:
            where += f" (from shard dataset(s) {', '.join(SOURCE_DATASETS[key])})"
        if "episode" in batch and "row" in batch:
            ep, row = int(batch["episode"][b]), int(batch["row"][b])
            where += f": corpus episode {ep}, row {row}"
            if isinstance(dataset, WindowDataset):
                e = dataset.manifest["episodes"][ep]
                file = dataset.root / dataset.manifest["shards"][e["shard"]]["file"]
                first = e["offset"] + row
                where += f" ({file} rows {first}-{first + dataset.T - 1})"
        return where + " is not finite"
    return None


class WindowDataset(Dataset):
    """Windows of one split of a corpus.

    Args:
        corpus: corpus directory (with manifest.json).
        split: "train" | "val" | "test".
        history: H, rows of context (T = H + 1 rows per window).
        partner_seed: when given (the `shuffle` arm), the privileged stream of each episode is
            read from a fixed partner episode: a derangement of this split's episodes drawn
            once from this seed, at the same relative position within the partner.
        with_pixels: False skips frames (privileged-only consumers).
        frame_cache_mb: keep the split's inflated frames in memory after their first read when
            they take at most this many MiB (``frame_cache_bytes``; 0: never). Every window of
            an episode then slices one array instead of reading and inflating its frames
            again: each frame belongs to ``T`` windows and is read every epoch. Each DataLoader
            worker holds its own copy.
    """

    def __init__(
        self,
        corpus: str | Path,
        split: str = "train",
        history: int = 3,
        partner_seed: int | None = None,
        with_pixels: bool = True,
        frame_cache_mb: float = 0,
    ):
        self.root = Path(corpus)
        self.manifest = open_corpus(self.root)
        if split not in self.manifest["splits"]:
            raise ValueError(
                f"unknown split {split!r}; the corpus has {list(self.manifest['splits'])}"
            )
        if history < 1:
            raise ValueError(f"history must be >= 1, got {history}")
        self.split = split
        self.history = history
        self.T = history + 1
        self.with_pixels = with_pixels
        self.episode_ids = np.asarray(self.manifest["splits"][split], np.int64)
        eps = [self.manifest["episodes"][i] for i in self.episode_ids]
        norm = self.manifest["norm"]
        self.obj_mean = np.asarray(norm["obj_mean"], np.float32)
        self.obj_std = np.asarray(norm["obj_std"], np.float32)
        self.ee_mean = np.asarray(norm["ee_mean"], np.float32)
        self.ee_std = np.asarray(norm["ee_std"], np.float32)
        self.config_index = {c: i for i, c in enumerate(self.manifest["configs"])}
        self._load_privileged(eps)
        starts = [np.arange(max(0, e["length"] - history)) for e in eps]
        self.index = np.concatenate(
            [np.stack([np.full(len(s), j), s], 1) for j, s in enumerate(starts) if len(s)]
            or [np.zeros((0, 2), np.int64)]
        ).astype(np.int64)
        if len(self.index) == 0:
            raise CorpusError(
                f"{self.root}: split {split!r} has no episode longer than {history} rows"
            )
        self.partner = None
        if partner_seed is not None:
            # Derange the episodes that have windows, so every partner has one too.
            eligible = np.array([j for j, e in enumerate(eps) if e["length"] >= self.T])
            self.partner = np.full(len(eps), -1)
            self.partner[eligible] = eligible[
                derangement(len(eligible), np.random.default_rng(partner_seed))
            ]
        self._files: dict[int, h5py.File] = {}
        self._pixels: dict[int, h5py.Dataset] = {}
        self._pid = None
        if frame_cache_mb < 0:
            raise ValueError(f"frame_cache_mb must be >= 0, got {frame_cache_mb}")
        self.cache_frames = with_pixels and 0 < self.frame_cache_bytes() <= frame_cache_mb * 2**20
        self._frame_cache: dict[int, np.ndarray] = {}

    # ---------------------------------------------------------------- loading
    def _load_privileged(self, eps) -> None:
        shards = self.manifest["shards"]
        by_shard: dict[int, list[int]] = {}
        for j, e in enumerate(eps):
            by_shard.setdefault(e["shard"], []).append(j)
        self.ep = [None] * len(eps)
        for si, js in by_shard.items():
            path = self.root / shards[si]["file"]  # checked against the manifest at open
            with h5py.File(path, "r") as h:
                cols = {c: h[c][:] for c in _PRIV_COLUMNS}
                geom, ext, mask = h["obj_geom"][:], h["obj_extent"][:], h["slot_mask"][:]
            for j in js:
                e = eps[j]
                r = slice(e["offset"], e["offset"] + e["length"])
                for c in _PRIV_COLUMNS:  # the values this split reads, checked once, here
                    check_finite(path, c, cols[c][r], e["offset"])
                check_finite(path, "obj_geom", geom[e["index"]][None], e["index"], "episode")
                check_finite(path, "obj_extent", ext[e["index"]][None], e["index"], "episode")
                self.ep[j] = {
                    "shard": si,
                    "offset": e["offset"],
                    "length": e["length"],
                    "config": self.config_index[e["config"]],
                    "geom": geom[e["index"]],
                    "extent": ext[e["index"]],
                    "mask": mask[e["index"]].astype(bool),
                    **{c: cols[c][r] for c in _PRIV_COLUMNS},
                }

    def frame_cache_bytes(self) -> int:
        """Bytes of this split's inflated frames (every row of its episodes, uint8)."""
        size = int(self.manifest["image_size"])
        return sum(int(e["length"]) for e in self.ep) * size * size * 3

    def episode_frames(self, j: int, start: int, stop: int) -> np.ndarray:
        """Rows [start, stop) of the ``j``-th episode of this split: (stop - start, S, S, 3)
        uint8, read (and inflated) in one HDF5 read, or sliced from the frame cache."""
        if self.cache_frames:
            return self._cached_episode(j)[start:stop].copy()
        ep = self.ep[j]
        return self._frames(ep["shard"], ep["offset"] + start, ep["offset"] + stop)

    def _cached_episode(self, j: int) -> np.ndarray:
        frames = self._frame_cache.get(j)
        if frames is None:
            ep = self.ep[j]
            frames = self._frames(ep["shard"], ep["offset"], ep["offset"] + ep["length"])
            self._frame_cache[j] = frames
        return frames

    def _frames(self, shard: int, start: int, stop: int) -> np.ndarray:
        if self._pid != os.getpid():  # fresh handles after a DataLoader fork
            self._files, self._pixels, self._pid = {}, {}, os.getpid()
        pixels = self._pixels.get(shard)
        if pixels is None:  # h5py's name lookup costs as much as a small read: once per shard
            f = self._files[shard] = h5py.File(
                self.root / self.manifest["shards"][shard]["file"], "r"
            )
            pixels = self._pixels[shard] = f["pixels"]
        return pixels[start:stop]

    # ---------------------------------------------------------------- items
    def __len__(self) -> int:
        return len(self.index)

    def privileged(self, ep: dict, rows: slice) -> dict[str, np.ndarray]:
        """Normalized privileged tokens of `rows` of episode record `ep`."""
        t = rows.stop - rows.start
        mask = ep["mask"]
        obj = np.zeros((t, NUM_SLOTS, OBJ_TOKEN_DIM), np.float32)
        raw = np.concatenate(
            [
                np.broadcast_to(ep["geom"], (t, NUM_SLOTS, ep["geom"].shape[-1])),
                np.broadcast_to(ep["extent"], (t, NUM_SLOTS, 3)),
                ep["obj_rot"][rows],
                ep["obj_pos"][rows],
            ],
            axis=-1,
        )
        obj[:, mask] = (raw[:, mask] - self.obj_mean) / self.obj_std
        ee = np.concatenate([ep["ee_rot"][rows], ep["ee_pos"][rows], ep["ee_open"][rows]], -1)
        ee = (ee - self.ee_mean) / self.ee_std
        pose = np.concatenate([obj[:, :, POSE_SLICE].reshape(t, -1), ee], -1)
        pose_mask = np.concatenate(
            [np.repeat(mask, POSE_SLICE.stop - POSE_SLICE.start), np.ones(ee.shape[-1], bool)]
        )
        assert pose.shape == (t, POSE_TARGET_DIM)
        return {
            "obj_tokens": obj,
            "ee_token": ee.astype(np.float32),
            "slot_mask": mask,
            "pose_target": pose.astype(np.float32),
            "pose_mask": pose_mask,
        }

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return self.window(i)

    def window(self, i: int, frames: np.ndarray | None = None) -> dict[str, torch.Tensor]:
        """Window ``i`` of ``index``; ``frames``: its (T, S, S, 3) pixels when the caller has
        decoded them already (``jepax.data.segments``), else they are read from the shard."""
        j, r = self.index[i]
        ep = self.ep[j]
        rows = slice(int(r), int(r) + self.T)
        item = {
            "action": ep["action"][r : r + self.history].astype(np.float32),
            "episode": np.int64(self.episode_ids[j]),
            "config": np.int64(ep["config"]),
            "row": np.int64(r),
        }
        if frames is not None:
            item["pixels"] = frames
        elif self.with_pixels:
            item["pixels"] = self.episode_frames(j, rows.start, rows.stop)
        src = ep
        if self.partner is not None:  # shuffle arm: same relative position in the partner
            src = self.ep[self.partner[j]]
            pr = int(round(r / max(ep["length"] - self.T, 1) * (src["length"] - self.T)))
            pr = min(max(pr, 0), src["length"] - self.T)
            rows = slice(pr, pr + self.T)
        priv = self.privileged(src, rows)
        item.update({k: priv[k] for k in PRIVILEGED_KEYS})
        return {k: torch.as_tensor(v) for k, v in item.items()}

    def __del__(self):
        for f in getattr(self, "_files", {}).values():
            try:
                f.close()
            except Exception:  # noqa: BLE001 - h5py may already be finalized at exit
                pass
