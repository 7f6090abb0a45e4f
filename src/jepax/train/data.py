"""The data a run trains on: `WindowDataModule` (rank-aware loaders over any window datasets)
and, for a corpus, its training and validation `WindowDataset`s (`corpus_datasets`) and the
config values the run takes from it (`derived_from_corpus`)."""

from __future__ import annotations

import lightning as L
import torch
from omegaconf import DictConfig
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from jepax.data.runs import RunPlan, run_loader
from jepax.data.segments import EpochPlan, GroupBatchSampler, SegmentBatches, cache_groups
from jepax.data.windows import WindowDataset
from jepax.objectives import get_arm
from jepax.train.config import Derived


class WindowDataModule(L.LightningDataModule):
    """Loaders over any window datasets; the sampler is built here so it knows the DDP rank.

    Args:
        train_dataset: items are window dicts (``jepax.data.batch``).
        val_dataset: same, or None for no validation.
        cfg: the run config (batch size, workers, seed).
    """

    def __init__(self, train_dataset: Dataset, val_dataset: Dataset | None, cfg: DictConfig):
        super().__init__()
        self.train_dataset = train_dataset
        self.val_dataset = val_dataset
        self.cfg = cfg

    def _per_device_batch(self) -> int:
        world = self.trainer.world_size
        bs = self.cfg.train.batch_size
        if bs % world:
            raise ValueError(f"train.batch_size={bs} must be divisible by world size {world}")
        return bs // world

    def _loader(self, ds: Dataset, train: bool) -> DataLoader:
        t = self.cfg.train
        per_device = self._per_device_batch()
        sampler = DistributedSampler(
            ds,
            num_replicas=self.trainer.world_size,
            rank=self.trainer.global_rank,
            shuffle=train,
            seed=self.cfg.seed,
            drop_last=train,
        )
        if train and len(sampler) < per_device:
            raise ValueError(
                f"training set has {len(ds)} windows, fewer than one batch of {per_device} per "
                f"device; lower train.batch_size"
            )
        return DataLoader(
            ds,
            batch_size=per_device,
            sampler=sampler,
            # Validation normalizes with batch statistics (``_validation_mode``): no ragged
            # last batch when there is at least one full one.
            drop_last=train or len(sampler) >= per_device,
            num_workers=t.num_workers,
            persistent_workers=t.num_workers > 0,
            pin_memory=torch.cuda.is_available(),
            # Own generator: worker seeding must not consume the global RNG stream.
            generator=torch.Generator().manual_seed(self.cfg.seed),
        )

    def _segment_loader(self, ds: Dataset) -> DataLoader:
        t = self.cfg.train
        if not isinstance(ds, WindowDataset):
            raise ValueError(
                "train.loader=segments reads a corpus (a WindowDataset); this training set is "
                f"a {type(ds).__name__}: use train.loader=windows"
            )
        plan = EpochPlan(
            ds, self._per_device_batch(), t.segment_group_batches, t.segment_windows, self.cfg.seed
        )
        sampler = GroupBatchSampler(
            plan, self.trainer.global_rank, self.trainer.world_size, t.segment_lanes
        )
        return self._batch_loader(
            SegmentBatches(ds, plan, cache_groups(t.segment_lanes, t.num_workers)), sampler
        )

    def _run_loader(self, ds: Dataset) -> DataLoader:
        t = self.cfg.train
        if not isinstance(ds, WindowDataset):
            raise ValueError(
                f"train.window_run={t.window_run} reads a corpus (a WindowDataset); this "
                f"training set is a {type(ds).__name__}: use train.window_run=1"
            )
        per_device = self._per_device_batch()
        if per_device % t.window_run:
            raise ValueError(
                f"the batch per device, {per_device}, must be a multiple of "
                f"train.window_run={t.window_run}"
            )
        return run_loader(
            ds,
            RunPlan(ds.index, per_device, t.window_run, self.cfg.seed),
            seed=self.cfg.seed,
            num_workers=t.num_workers,
            pin_memory=torch.cuda.is_available(),
            rank=self.trainer.global_rank,
            world_size=self.trainer.world_size,
        )

    def _batch_loader(self, batches: Dataset, sampler) -> DataLoader:
        """A loader of a dataset whose items are whole batches, in ``sampler``'s order."""
        t = self.cfg.train
        return DataLoader(
            batches,
            batch_size=None,
            sampler=sampler,
            num_workers=t.num_workers,
            persistent_workers=t.num_workers > 0,
            pin_memory=torch.cuda.is_available(),
            generator=torch.Generator().manual_seed(self.cfg.seed),
        )

    def train_dataloader(self) -> DataLoader:
        if self.cfg.train.window_run > 1:
            return self._run_loader(self.train_dataset)
        if self.cfg.train.loader == "segments":
            return self._segment_loader(self.train_dataset)
        return self._loader(self.train_dataset, train=True)

    def val_dataloader(self) -> DataLoader | list:
        return [] if self.val_dataset is None else self._loader(self.val_dataset, train=False)


def derived_from_corpus(cfg: DictConfig, manifest: dict) -> list[Derived]:
    """The values a run takes from its corpus (`Derived`): the action encoder's input width is
    the corpus's action chunk; recorded in resolved.yaml and meta.json, not written into
    config.yaml."""
    chunk = manifest.get("action", {}).get("chunk_dim", cfg.model.action_dim)
    if chunk == cfg.model.action_dim:
        return []
    return [Derived("model.action_dim", chunk, "the corpus's action chunk width")]


def corpus_datasets(cfg: DictConfig, manifest: dict) -> tuple[WindowDataset, WindowDataset]:
    """The training and validation windows of the corpus ``cfg.data`` (its ``manifest``): for
    an arm with a partner (shuffle), both re-paired by a derangement seeded with the run's
    seed; the frame cache budget ``train.frame_cache_mb`` shared by the loader workers."""
    partner = cfg.seed if get_arm(cfg.arm).partner else None
    # The cache budget is for all processes: every DataLoader worker holds its own copy.
    cache = cfg.train.frame_cache_mb / max(1, cfg.train.num_workers)
    train_ds = WindowDataset(
        cfg.data, "train", history=cfg.model.history, partner_seed=partner, frame_cache_mb=cache
    )
    # Validation evaluates the arm's own objective on held-out episodes: for shuffle, with the
    # validation episodes deranged the same way, so its val curve is its training loss's.
    val_partner = partner
    eps = manifest["episodes"]
    long_enough = [
        i for i in manifest["splits"].get("val", []) if eps[i]["length"] > cfg.model.history
    ]
    if partner is not None and len(long_enough) < 2:
        print(
            "jepax train: the val split has < 2 episodes, too few to derange: shuffle is "
            "validated on the true pairing"
        )
        val_partner = None
    val_ds = WindowDataset(
        cfg.data, "val", history=cfg.model.history, partner_seed=val_partner, frame_cache_mb=cache
    )
    return train_ds, val_ds
