"""The run loader (``train.window_run=k``, k > 1): batches of runs of consecutive windows, each
distinct frame carried (and encoded) once.

Consecutive windows of one episode share T - 1 = H frames, so a run of k of them spans only
k + H distinct frames where k separate windows carry k x T. This loader builds batches of such
runs and ships every run's frames once, with an index that gathers each window's rows:

    epoch e, rank r:
      runs      each episode's windows (``WindowDataset.index`` order: episode, start row) cut
                into consecutive pieces of k from its first window; the last piece of an
                episode holds (windows mod k) windows when k does not divide its window count,
                so an episode with fewer than k windows is one shorter run (never dropped,
                never crossing into another episode)
      order     the runs permuted (seeded by (seed, e)) and concatenated: a sequence of windows
      batches   that sequence cut into batches of b windows (b: the batch per device; the
                incomplete tail dropped); batch n belongs to rank n mod world (the last
                incomplete round of ranks dropped). A run that straddles a batch boundary is
                split into two shorter runs; this happens only after a shorter run, i.e. never
                when k divides every episode's window count (b is a multiple of k)

Each batch is a pure function of (seed, epoch, n): any number of DataLoader workers gives the
same batches in the same order, and a resume at an epoch boundary replays them. Items are
collated batches in the run layout of ``jepax.data.batch`` (``frames`` + ``frame_index``
instead of ``pixels``); every other key is exactly what ``WindowDataset`` + ``default_collate``
gives for the same windows (privileged columns, the shuffle arm's partner columns included:
they are per window). ``as_windows`` turns a run batch back into the window layout.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler, default_collate

from jepax.data.windows import WindowDataset


class RunPlan:
    """The runs and batches of every epoch (module docstring).

    Args:
        index: (N, 2) ``WindowDataset.index``: (episode position, start row) of every window,
            the windows of one episode contiguous and in row order.
        batch: windows per batch (per device), a multiple of ``k``.
        k: windows per run (``train.window_run``).
        seed: run seed.
    """

    def __init__(self, index: np.ndarray, batch: int, k: int, seed: int) -> None:
        if k < 1 or batch < 1 or batch % k:
            raise ValueError(
                f"the run loader needs a batch that is a multiple of the run length k >= 1, "
                f"got batch {batch} and k {k}"
            )
        self.batch, self.k, self.seed = batch, k, seed
        ep = np.asarray(index)[:, 0]
        first = np.r_[True, ep[1:] != ep[:-1]]
        run_start = np.maximum.accumulate(np.where(first, np.arange(len(ep)), 0))
        starts = first | ((np.arange(len(ep)) - run_start) % k == 0)
        self.runs = np.split(np.arange(len(ep)), np.flatnonzero(starts)[1:])
        """Window ids of every run (before batch boundaries split any)."""
        self.num_windows = len(ep)
        self.num_batches = self.num_windows // batch
        self._epoch: int | None = None
        self._order = self._run_of = np.zeros(0, np.int64)

    def order(self, epoch: int) -> tuple[np.ndarray, np.ndarray]:
        """(window ids, run number of each) of the epoch's sequence: the runs permuted."""
        if self._epoch != epoch:
            perm = np.random.default_rng([self.seed, epoch, 0x52E]).permutation(len(self.runs))
            self._order = np.concatenate([self.runs[i] for i in perm])
            self._run_of = np.repeat(perm, [len(self.runs[i]) for i in perm])
            self._epoch = epoch
        return self._order, self._run_of

    def batch_runs(self, epoch: int, n: int) -> list[np.ndarray]:
        """The runs of batch ``n`` of ``epoch``: window ids, b in all, consecutive windows of
        one episode within each run."""
        ids, run_of = self.order(epoch)
        sl = slice(n * self.batch, (n + 1) * self.batch)
        ids, run_of = ids[sl], run_of[sl]
        return np.split(ids, np.flatnonzero(np.diff(run_of) != 0) + 1)


class RunBatchSampler(Sampler):
    """Yields (epoch, n) for this rank's batches n = rank, rank + world, ... of ``plan``.

    Args:
        plan: the run plan.
        rank, world: this process's DDP rank and the world size.
    """

    def __init__(self, plan: RunPlan, rank: int = 0, world: int = 1) -> None:
        self.plan, self.rank, self.world = plan, rank, world
        self.epoch = 0
        nb = plan.num_batches
        self.batches = list(range(rank, nb - nb % world, world))
        if not self.batches:
            raise ValueError(
                f"training set has {plan.num_windows} windows, fewer than one batch of "
                f"{plan.batch} per device for {world} rank(s); lower train.batch_size"
            )

    def set_epoch(self, epoch: int) -> None:
        """Called by Lightning at every epoch start."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.batches)

    def __iter__(self) -> Iterator[tuple[int, int]]:
        for n in self.batches:
            yield (self.epoch, n)


class RunBatches(Dataset):
    """Map-style dataset of whole run batches; index = (epoch, n) from ``RunBatchSampler``.

    Args:
        ds: the split's windows (``with_pixels``: the frames of a run are read in one read).
        plan: the run plan over ``ds.index``.
    """

    def __init__(self, ds: WindowDataset, plan: RunPlan) -> None:
        self.ds, self.plan = ds, plan

    def __len__(self) -> int:
        return self.plan.num_batches

    def __getitem__(self, key: tuple[int, int]) -> dict[str, torch.Tensor]:
        epoch, n = (int(x) for x in key)
        return run_batch(self.ds, self.plan.batch_runs(epoch, n))


def run_batch(ds: WindowDataset, runs: list[np.ndarray]) -> dict[str, torch.Tensor]:
    """The run-layout batch of ``runs`` (each: window ids of consecutive windows of one
    episode of ``ds``): the windows in the order given, with

        frames       uint8 (F, S, S, 3)  each run's rows [r_first, r_last + T), run after run
                                         (F = sum over runs of len(run) + H)
        frame_index  int64 (B, T)        frames[frame_index[b, t]] is row t of window b

    in place of ``pixels``; every other key as ``default_collate`` of ``ds.window``."""
    T = ds.T
    items, frames, index, offset = [], [], [], 0
    for run in runs:
        j = int(ds.index[run[0], 0])
        rows = ds.index[run, 1]
        if (ds.index[run, 0] != j).any() or (np.diff(rows) != 1).any():
            raise ValueError(f"run {run.tolist()} is not consecutive windows of one episode")
        lo, hi = int(rows[0]), int(rows[-1]) + T
        f = ds.episode_frames(j, lo, hi) if ds.with_pixels else None
        for i, r in zip(run, rows, strict=True):
            w = ds.window(int(i), frames=None if f is None else f[int(r) - lo : int(r) - lo + T])
            w.pop("pixels", None)
            items.append(w)
            index.append(offset + int(r) - lo + np.arange(T))
        if f is not None:
            frames.append(f)
        offset += hi - lo
    batch = default_collate(items)
    if frames:
        batch["frames"] = torch.from_numpy(np.concatenate(frames))
        batch["frame_index"] = torch.from_numpy(np.stack(index).astype(np.int64))
    return batch


def as_windows(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The window layout of a run batch: ``pixels`` (B, T, S, S, 3) = frames[frame_index],
    without ``frames`` and ``frame_index``; a window batch is returned unchanged."""
    if "frame_index" not in batch:
        return batch
    out = {k: v for k, v in batch.items() if k not in ("frames", "frame_index")}
    out["pixels"] = batch["frames"][batch["frame_index"]]
    return out


def run_loader(
    ds: WindowDataset,
    plan: RunPlan,
    *,
    seed: int,
    num_workers: int = 0,
    pin_memory: bool = False,
    rank: int = 0,
    world_size: int = 1,
) -> DataLoader:
    """A loader of `plan`'s whole run-layout batches over `ds` for one rank, in
    `RunBatchSampler`'s order (``loader.sampler.set_epoch(e)`` picks the epoch); ``seed`` seeds
    only the workers, the batches are `plan`'s."""
    return DataLoader(
        RunBatches(ds, plan),
        batch_size=None,
        sampler=RunBatchSampler(plan, rank, world_size),
        num_workers=num_workers,
        persistent_workers=num_workers > 0,
        pin_memory=pin_memory,
        generator=torch.Generator().manual_seed(seed),
    )


def passes(loader: DataLoader) -> Iterator[dict]:
    """The batches of ``loader``, pass after pass, without end; a sampler with ``set_epoch``
    (`RunBatchSampler`) is told each pass's epoch: 0, 1, ..."""
    set_epoch = getattr(loader.sampler, "set_epoch", None)
    for epoch in itertools.count():
        if set_epoch is not None:
            set_epoch(epoch)
        yield from loader
