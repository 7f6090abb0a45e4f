"""The segment loader (``train.loader=segments``): every frame inflated once per epoch.

``WindowDataset`` reads each window's T = H + 1 frames on its own, so with gzip frames every
frame is inflated T times an epoch (it belongs to T windows). This loader reads contiguous
episode *segments* instead and cuts all their windows from one decode:

    epoch e, rank r:
      windows   the split's windows in ``WindowDataset.index`` order (episode, start row)
      segments  runs of up to ``segment_windows`` consecutive windows of one episode
      order     the segments permuted (seeded by (seed, e)) and concatenated: a sequence of
                windows in which neighbours share frames
      groups    that sequence cut into groups of ``group_batches`` x b windows (b: the batch
                per device; the last incomplete group is dropped, a different one each epoch);
                group g belongs to rank g mod world
      batches   a group's rows are read segment piece by segment piece (one HDF5 read each),
                its windows shuffled (seeded by (seed, e, g)) and cut into ``group_batches``
                batches of b

A batch is a pure function of (seed, epoch, group, k): resuming at an epoch boundary replays
the same batches, any number of workers gives the same batches in the same order, and the
number of batches per epoch is fixed (the schedule's step count does not depend on the
permutation). ``GroupBatchSampler`` interleaves the batches of ``lanes`` groups at a time, in
an order independent of the worker count; with the worker count dividing ``lanes`` all
batches of a group go to one DataLoader worker, which keeps the group decoded: each frame is
inflated once per epoch (plus the H rows shared where a segment is cut at a group boundary).

Mixing: a batch holds windows of about ``group_batches x b / segment_windows`` segments
(tiny preset, defaults: 64 x 8 / 16 = 32 segments per batch of 64), where the per-window
reader draws every window independently. Items are the collated batches of
``jepax.data.batch``, exactly what ``WindowDataset`` + ``default_collate`` gives for the same
windows (tested).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterator

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler, default_collate

from jepax.data.windows import WindowDataset


class EpochPlan:
    """The windows of every group of one epoch (module docstring).

    Args:
        ds: the split's windows.
        batch: windows per batch (per device).
        group_batches: batches per group.
        segment_windows: most windows per segment.
        seed: run seed.
    """

    def __init__(
        self, ds: WindowDataset, batch: int, group_batches: int, segment_windows: int, seed: int
    ) -> None:
        if batch < 1 or group_batches < 1 or segment_windows < 1:
            raise ValueError(
                f"segment loader needs batch, group_batches, segment_windows >= 1, got "
                f"{batch}, {group_batches}, {segment_windows}"
            )
        self.batch, self.group_batches, self.seed = batch, group_batches, seed
        self.group_size = batch * group_batches
        # Segment boundaries over WindowDataset.index (windows of one episode are contiguous
        # there and in row order): a new segment at every episode change and every
        # segment_windows windows.
        ep = ds.index[:, 0]
        first = np.r_[True, ep[1:] != ep[:-1]]
        run_start = np.maximum.accumulate(np.where(first, np.arange(len(ep)), 0))
        starts = first | ((np.arange(len(ep)) - run_start) % segment_windows == 0)
        self.segments = np.split(np.arange(len(ep)), np.flatnonzero(starts)[1:])
        self.num_windows = len(ep)
        self._order_epoch: int | None = None  # the epoch whose order ``_order`` holds
        self._order = np.zeros(0, np.int64)
        self.num_groups = self.num_windows // self.group_size
        if self.num_groups == 0:
            raise ValueError(
                f"the segment loader needs at least one group of {group_batches} x {batch} = "
                f"{self.group_size} windows; the split has {self.num_windows}. Lower "
                "train.segment_group_batches or train.batch_size, or use train.loader=windows"
            )

    def order(self, epoch: int) -> np.ndarray:
        """Window ids of the epoch in segment-permuted order (computed once per epoch and
        process: every group of the epoch slices it)."""
        if self._order_epoch != epoch:
            rng = np.random.default_rng([self.seed, epoch, 0x5E6])
            perm = rng.permutation(len(self.segments))
            self._order = np.concatenate([self.segments[i] for i in perm])
            self._order_epoch = epoch
        return self._order

    def group_windows(self, epoch: int, group: int) -> np.ndarray:
        """Window ids of ``group``, shuffled; batch k is ``[k * batch : (k + 1) * batch]``."""
        ids = self.order(epoch)[group * self.group_size : (group + 1) * self.group_size]
        rng = np.random.default_rng([self.seed, epoch, group, 0xB47])
        return ids[rng.permutation(len(ids))]


class SegmentBatches(Dataset):
    """Map-style dataset of whole batches; index = (epoch, group, k) from ``GroupBatchSampler``.

    Args:
        ds: the split's windows (its shard handles are opened per worker process).
        plan: the epoch plan.
        cache_groups: decoded groups kept per process (a worker serves ``lanes / workers``
            groups at a time: ``GroupBatchSampler``).
    """

    def __init__(self, ds: WindowDataset, plan: EpochPlan, cache_groups: int = 1) -> None:
        self.ds, self.plan = ds, plan
        self.cache_groups = max(1, cache_groups)
        self._cache: OrderedDict[tuple[int, int], tuple[np.ndarray, dict[int, dict]]] = (
            OrderedDict()
        )
        self.rows_read = 0
        """Frames this process has inflated (for tests and benchmarks)."""

    def __len__(self) -> int:
        return self.plan.num_groups * self.plan.group_batches

    def _decode(self, epoch: int, group: int) -> tuple[np.ndarray, dict[int, dict]]:
        ids = self.plan.group_windows(epoch, group)
        ds, T = self.ds, self.ds.T
        items: dict[int, dict] = {}
        # Read the group's windows piece by piece: a run of consecutive window ids of one
        # episode spans rows [r_min, r_max + T), which one read inflates once.
        sorted_ids = np.sort(ids)
        cut = (np.diff(sorted_ids) != 1) | (np.diff(ds.index[sorted_ids, 0]) != 0)
        for piece in np.split(sorted_ids, np.flatnonzero(cut) + 1):
            j = int(ds.index[piece[0], 0])
            rows = ds.index[piece, 1]
            lo, hi = int(rows.min()), int(rows.max()) + T
            frames = ds.episode_frames(j, lo, hi) if ds.with_pixels else None
            self.rows_read += hi - lo
            for i, r in zip(piece, rows, strict=True):
                f = None if frames is None else frames[int(r) - lo : int(r) - lo + T]
                items[int(i)] = ds.window(int(i), frames=f)
        return ids, items

    def __getitem__(self, key: tuple[int, int, int]) -> dict[str, torch.Tensor]:
        epoch, group, k = (int(x) for x in key)
        entry = self._cache.get((epoch, group))
        if entry is None:
            entry = self._cache[(epoch, group)] = self._decode(epoch, group)
            while len(self._cache) > self.cache_groups:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end((epoch, group))
        ids, items = entry
        b = self.plan.batch
        return default_collate([items[int(i)] for i in ids[k * b : (k + 1) * b]])


def cache_groups(lanes: int, workers: int) -> int:
    """Decoded groups one process must keep so that each group is decoded once: the lanes it
    serves at a time (``workers`` dividing ``lanes``; 0 workers = the main process)."""
    return -(-lanes // max(1, workers))


class GroupBatchSampler(Sampler):
    """Yields (epoch, group, k) for this rank's groups: blocks of ``lanes`` groups, their
    batches interleaved (k = 0 of every group of the block, then k = 1, ...).

    The order does not depend on the number of DataLoader workers (a run's trajectory does
    not). The DataLoader hands index p to worker p mod W, so with W dividing ``lanes`` every
    group is served by one worker, which decodes it once (``cache_groups``); other worker
    counts give the same batches with some groups decoded twice.

    Args:
        plan: the epoch plan.
        rank, world: this process's DDP rank and the world size.
        lanes: groups interleaved per block.
    """

    def __init__(self, plan: EpochPlan, rank: int = 0, world: int = 1, lanes: int = 16) -> None:
        if lanes < 1:
            raise ValueError(f"segment loader lanes must be >= 1, got {lanes}")
        self.plan, self.rank, self.world, self.lanes = plan, rank, world, lanes
        self.epoch = 0
        self.groups = list(range(rank, plan.num_groups - plan.num_groups % world, world))
        if not self.groups:
            raise ValueError(
                f"the segment loader has {plan.num_groups} group(s) for {world} ranks; lower "
                "train.segment_group_batches or use train.loader=windows"
            )

    def set_epoch(self, epoch: int) -> None:
        """Called by Lightning at every epoch start."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.groups) * self.plan.group_batches

    def __iter__(self) -> Iterator[tuple[int, int, int]]:
        for block in range(0, len(self.groups), self.lanes):
            groups = self.groups[block : block + self.lanes]
            for k in range(self.plan.group_batches):
                for g in groups:
                    yield (self.epoch, g, k)
