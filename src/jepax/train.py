"""Training: one LightningModule for every arm, and the trainer assembly.

Usage (what ``jepax train`` does)::

    from jepax.train import compose_config, train
    cfg = compose_config("smoke", ["arm=jepax", "out=runs/demo"])
    run_dir = train(cfg, train_dataset, val_dataset)   # any Dataset of window dicts

    # command line: jepax train arm=jepax data=<corpus> preset=tiny out=runs/jepax-tiny
    #               jepax train ... train.devices=4 train.num_nodes=2        (Lightning DDP)

``train`` takes any ``torch.utils.data.Dataset`` whose items are the window dict of
``jepax.data.batch`` (the CLI builds ``WindowDataset(corpus, split=..., history=cfg.model.history,
partner=<derangement> if get_arm(cfg.arm).partner else None)``).

The run directory::

    config.yaml       the RunConfig as composed from the command line (the user's config)
    resolved.yaml     the RunConfig the run is built from: config.yaml with the values taken
                      from the inputs (``Derived``: the corpus's action width) applied; meta.json
                      ``derived`` lists each with its composed value and its source
    meta.json         seed, git commit, arm, world size, start time, resume history
    metrics.jsonl     one row per optimizer step (every loss term, total, lr) and per validation
    tensorboard/      the same rows for `tensorboard --logdir runs/` (train/<term>, val/<term>, lr)
    csv/metrics.csv   the same rows as a table (Lightning's CSVLogger); both rebuilt on resume
    loss_curve.png    the validation prediction loss with the convergence verdict
    ckpt/last.ckpt    model + optimizer + scheduler + loop state, rewritten atomically each epoch
    deploy/           weights.pt + config.json: the visual-only model, swm's LeWM layout
    snapshots/step-N/ the same, at the train.snapshots fractions of the budget (if any)

Reproducibility: the run is seeded once here; the data order is a function of (seed, epoch)
(``DistributedSampler``), the SIGReg directions of (seed, call index) and the dropout masks of
(seed, step, rank) (the global RNG is reseeded at every step), so two runs with one seed produce
identical metrics and a run resumed from ``ckpt/last.ckpt`` continues exactly as an
uninterrupted one would.
"""

from __future__ import annotations

import copy
import importlib.util
import json
import math
import os
import shutil
import time
from collections.abc import Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.fabric.utilities.cloud_io import get_filesystem
from lightning.pytorch.callbacks import TQDMProgressBar
from lightning.pytorch.plugins.io import TorchCheckpointIO
from lightning.pytorch.utilities import move_data_to_device
from omegaconf import DictConfig, OmegaConf
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from jepax import signals
from jepax.curves import (
    ConvergenceConfig,
    check_snapshot_cooldown,
    check_snapshot_fractions,
    convergence,
    plot_loss_curve,
    read_metrics,
)
from jepax.data.segments import EpochPlan, GroupBatchSampler, SegmentBatches, cache_groups
from jepax.data.windows import WindowDataset, nonfinite_input
from jepax.dirkind import check_kind, claim_dir
from jepax.identity import HARDWARE_KEYS, RunMismatchError, flatten
from jepax.locks import DirLock
from jepax.models.config import ModelConfig
from jepax.models.lewm_interop import export_lewm
from jepax.models.sigreg import SIGReg
from jepax.objectives import (
    LossConfig,
    NonFiniteLossError,
    TrainingSystem,
    combine,
    compute_terms,
    get_arm,
    loss_weights,
    nonfinite_error,
)

RUN_DIR_ENV = "JEPAX_RUN_DIR"
"""Set by rank 0 so that DDP processes re-launched by Lightning write to the same run dir."""


# ------------------------------------------------------------------------------------ config


@dataclass
class OptimConfig:
    """AdamW with linear warmup and cosine decay, stepped every optimizer step (Appendix G)."""

    lr: float = 7e-5
    """Peak learning rate (paper: 7e-5)."""
    weight_decay: float = 1e-3
    """AdamW weight decay, applied to every parameter as in LeWM (paper: 1e-3)."""
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    """AdamW betas (PyTorch defaults; the paper states none)."""
    warmup_frac: float = 0.05
    """Fraction of all optimizer steps spent in the linear warmup (the paper gives no length)."""
    min_lr_frac: float = 0.0
    """Final learning rate of the cosine, as a fraction of lr."""


@dataclass
class TrainConfig:
    """Loop, hardware and checkpointing settings."""

    epochs: int = 40
    """Training epochs (paper: 40); the budget unless ``steps`` is set."""
    steps: int | None = None
    """Budget in optimizer steps; when set it replaces ``epochs`` (the warmup + cosine schedule
    spans exactly these steps, and training stops after the last one, mid-epoch if need be)."""
    val_points: int = 20
    """Validations spread evenly over the budget (the last one at the final step): the
    validation curve of ``loss_curve.png`` and of the convergence verdict."""
    batch_size: int = 256
    """Global batch size, split evenly over devices x nodes (paper: 256)."""
    precision: str = "auto"
    """Lightning precision; "auto" is bf16-mixed on GPUs that support it, else 32-true."""
    grad_clip: float = 1.0
    """Gradient-norm clipping threshold (paper: 1.0)."""
    num_workers: int = 8
    """DataLoader worker processes per device."""
    frame_cache_mb: float = 1024
    """Hold a split's inflated frames in memory after their first read when all the copies
    (one per DataLoader worker, ``num_workers``) take at most this many MiB; 0: never. A small
    corpus (Two-Room tiny: 61 MiB) is then read from disk once instead of once per window per
    epoch (``WindowDataset``)."""
    accelerator: str = "auto"
    """Lightning accelerator: auto | cpu | gpu."""
    devices: Any = 1
    """Devices per node (an int, a list of ids, or "auto"); > 1 runs Lightning DDP."""
    num_nodes: int = 1
    """Nodes (multi-node DDP: launch one process per node with the usual env variables)."""
    strategy: str = "auto"
    """Lightning strategy; "auto" is DDP when devices x nodes > 1."""
    sync_batchnorm: bool = False
    """Synchronize BatchNorm statistics across DDP ranks (LeWM does not)."""
    stop_after_epochs: int | None = None
    """Stop this invocation after this many epochs in total (schedule still spans `epochs`):
    for time-limited jobs, which resume from ckpt/last.ckpt."""
    resume: bool = True
    """Resume from <out>/ckpt/last.ckpt when it exists."""
    progress: bool = True
    """Show the progress bar."""
    logger: str = "tensorboard"
    """Where the curves go besides metrics.jsonl (the record every jepax tool reads, from which
    these are rebuilt on resume): ``tensorboard`` (<run>/tensorboard/, for ``tensorboard
    --logdir runs/``, and <run>/csv/metrics.csv), ``wandb`` (opt-in, needs ``pip install
    wandb``; and the CSV), ``csv``, or ``none``. Tags: train/<term>, val/<term>, lr."""
    loader: str = "windows"
    """Training batches: ``windows`` (each window read on its own, fully shuffled) or
    ``segments`` (contiguous episode segments, every frame inflated once per epoch; batches mix
    ~segment_group_batches x batch / segment_windows segments: ``jepax.data.segments``)."""
    segment_windows: int = 16
    """``loader=segments``: most windows per segment."""
    segment_group_batches: int = 8
    """``loader=segments``: batches cut from one shuffled group of segments."""
    segment_lanes: int = 16
    """``loader=segments``: groups whose batches are interleaved; each frame is inflated once
    per epoch when ``num_workers`` divides it (any value gives the same batches)."""
    compile: bool = False
    """``torch.compile`` the encoder, the predictor(s) and the physical encoder (in place: the
    state dict, checkpoints and deploy/ keep their names). For GPUs; on a 2-core CPU the
    tiny visual step compiled for 127 s and then ran slower (0.735 vs 0.655 s/step)."""
    compile_backend: str = "inductor"
    """``torch.compile`` backend (``aot_eager`` checks the plumbing without code generation)."""
    optimizer_kernel: str = "auto"
    """AdamW implementation: ``fused`` (one kernel for all parameters), ``foreach``, or
    ``auto`` (fused on CUDA, foreach elsewhere). Same update up to float rounding."""
    optim: OptimConfig = field(default_factory=OptimConfig)
    """Optimizer and schedule."""
    loss: LossConfig = field(default_factory=LossConfig)
    """Loss weights and SIGReg settings."""
    convergence: ConvergenceConfig = field(default_factory=ConvergenceConfig)
    """The rule that decides whether a run has converged (``jepax.curves``)."""
    snapshots: list[float] = field(default_factory=list)
    """Fractions of the budget (each in (0, 1)) at which the deployed model is also written to
    ``snapshots/step-<N>/`` (weights.pt + config.json, deploy/'s layout). Probing a snapshot
    beside the final model is the probe test of convergence (``jepax.curves.probe_settling``;
    ``jepax demo`` and ``jepax sweep`` use [0.4] with ``snapshot_cooldown=0.1``). Never
    changes training."""
    snapshot_cooldown: float = 0.0
    """Length, as a fraction of the budget, of the annealing branch each snapshot gets before
    it is written: a copy of the run (weights, optimizer moments) trains that many more steps
    with the learning rate falling linearly from the run's to zero (``cooldown_branch``). 0:
    the snapshot is the run's model at its step, un-annealed. Inside a cosine schedule such a
    model is not the model of a shorter budget (the run's final model has had its annealing,
    the snapshot not), so comparing them measures the annealing; with a cooldown the snapshot
    at 0.4 of the budget plus 0.1 annealed is the model of half the budget, and the probe test
    becomes the budget sweep's doubling test inside one run (``jepax.curves``). Never changes
    the run's own trajectory (tested). Under DDP the branch runs on rank 0 while the other
    ranks wait at their next step."""


@dataclass
class RunConfig:
    """Everything ``jepax train`` reads; ``config.yaml`` in the run dir is this, resolved."""

    arm: str = "visual"
    """visual | jepax | cross_only | share_only | align_only | distill | regress | shuffle |
    fut_abs | fut_delta (see jepax.objectives.ARMS)."""
    seed: int = 0
    """The one seed of the run."""
    out: str | None = None
    """Run directory; default runs/<time>-<arm>-<preset>."""
    data: str | None = None
    """Corpus directory (read by the CLI, which builds the datasets)."""
    preset: str = "tiny"
    """Name of the size preset the config was composed from (smoke | tiny | paper)."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """Model sizes."""
    train: TrainConfig = field(default_factory=TrainConfig)
    """Training settings."""


def register_configs() -> None:
    """Register the structured schema ``jepax_train_schema`` with Hydra's ConfigStore."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="jepax_train_schema", node=RunConfig)


def epoch_budget(overrides: Sequence[str]) -> list[str]:
    """``overrides`` plus ``train.steps=null`` when they set ``train.epochs`` but not
    ``train.steps``: an epoch budget on the command line replaces a preset's step budget (the
    tiny preset's) instead of being silently outranked by it."""
    keys = {o.split("=", 1)[0].lstrip("+~") for o in overrides}
    if "train.epochs" in keys and "train.steps" not in keys:
        return [*overrides, "train.steps=null"]
    return list(overrides)


def compose_config(preset: str = "tiny", overrides: Sequence[str] = ()) -> DictConfig:
    """Compose the training config from ``conf/jepax_train.yaml`` and a size preset.

    Args:
        preset: smoke | tiny | paper; selects ``model/<preset>`` and ``train/<preset>``
            (a ``preset=<name>`` entry in ``overrides`` wins).
        overrides: Hydra overrides, e.g. ``["arm=jepax", "train.epochs=3"]`` (``train.epochs``
            without ``train.steps`` also sets ``train.steps=null``: an epoch budget).

    Returns:
        The composed, schema-checked config.
    """
    from jepax import conf

    rest = []
    for o in overrides:
        if o.startswith("preset="):
            preset = o.split("=", 1)[1]
        else:
            rest.append(o)
    register_configs()
    presets = conf.expand_presets([f"preset={preset}"], ("model", "train"), field=True)
    return conf.compose("jepax_train", [*presets, *epoch_budget(rest)])


def resolve_config(cfg: RunConfig | DictConfig | dict) -> DictConfig:
    """Merge ``cfg`` onto the schema (checks field names and types) and resolve it."""
    merged = OmegaConf.merge(OmegaConf.structured(RunConfig), cfg)
    OmegaConf.resolve(merged)
    get_arm(merged.arm)  # fail early on a typo
    t = merged.train
    for key, value in (
        ("train.epochs", t.epochs),
        ("train.batch_size", t.batch_size),
        ("train.val_points", t.val_points),
    ):
        if value < 1:
            raise ValueError(f"{key} must be >= 1, got {value}")
    if t.steps is not None and t.steps < 1:
        raise ValueError(f"train.steps must be >= 1 (or null for an epoch budget), got {t.steps}")
    if merged.seed < 0:
        raise ValueError(f"seed must be >= 0, got {merged.seed}")
    check_logger(t.logger)
    if t.loader not in LOADERS:
        raise ValueError(f"train.loader must be one of {', '.join(LOADERS)}, got {t.loader!r}")
    for key in ("segment_windows", "segment_group_batches", "segment_lanes"):
        if t[key] < 1:
            raise ValueError(f"train.{key} must be >= 1, got {t[key]}")
    optimizer_kernel(t.optimizer_kernel, torch.device("cpu"))  # an unknown name, before any write
    check_snapshot_fractions(t.snapshots)
    check_snapshot_cooldown(t.snapshot_cooldown)
    return merged


# ------------------------------------------------------------------------------------ module


def _lr_lambda(total: int, warmup: int, min_frac: float):
    import math

    def f(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        progress = min(1.0, (step - warmup) / max(1, total - warmup))
        return min_frac + (1 - min_frac) * 0.5 * (1 + math.cos(math.pi * progress))

    return f


LOADERS = ("windows", "segments")
"""Values of ``train.loader``."""
OPTIMIZER_KERNELS = ("auto", "fused", "foreach")
"""Values of ``train.optimizer_kernel``."""


def optimizer_kernel(name: str, device: torch.device) -> str:
    """The AdamW flag (``fused`` or ``foreach``) for ``train.optimizer_kernel`` on ``device``."""
    if name not in OPTIMIZER_KERNELS:
        raise ValueError(
            f"train.optimizer_kernel must be one of {', '.join(OPTIMIZER_KERNELS)}, got {name!r}"
        )
    if name == "auto":
        return "fused" if device.type == "cuda" else "foreach"
    return name


def compiled_modules(system: TrainingSystem) -> list[torch.nn.Module]:
    """The modules ``train.compile`` compiles: where the step's FLOPs are."""
    mods = [system.wm.encoder, system.wm.predictor, system.physical, system.phys_predictor]
    return [m for m in mods if m is not None]


class JepaxModule(L.LightningModule):
    """The training system of one arm wrapped for Lightning (one code path for every arm).

    Args:
        config: the run config (``RunConfig`` layout). The argument is named like the saved
            hyperparameter, so ``JepaxModule.load_from_checkpoint("ckpt/last.ckpt")`` rebuilds
            the whole training system (physical branch and heads included) from a checkpoint.
    """

    def __init__(self, config: DictConfig | dict) -> None:
        super().__init__()
        cfg = resolve_config(config)
        self.cfg = cfg
        # The checkpoint carries the resolved config, so a checkpoint alone rebuilds its run.
        self.save_hyperparameters({"config": OmegaConf.to_container(cfg)})
        self.arm = get_arm(cfg.arm)
        loss_cfg = OmegaConf.to_object(cfg.train.loss)
        self.system = TrainingSystem(cfg.model, loss_cfg, self.arm, seed=cfg.seed)
        self.weights = loss_weights(self.arm, loss_cfg)
        self.defer_finite_check = False
        """Set by ``MetricsLog``, which checks every step's terms when it reads them."""
        if cfg.train.compile:
            for m in compiled_modules(self.system):
                m.compile(backend=cfg.train.compile_backend)

    def _terms(
        self, batch: dict, split: str, check_finite: bool = True
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        terms = compute_terms(self.system, batch)
        where = f"arm={self.arm.name} {split} step={self.global_step}"
        try:
            return combine(terms, self.weights, where=where, check_finite=check_finite), terms
        except NonFiniteLossError as e:
            raise self.explain_nonfinite(e, batch, split) from None

    def explain_nonfinite(
        self, error: NonFiniteLossError, batch: dict, split: str
    ) -> NonFiniteLossError:
        """``error``, prefixed with the non-finite input of ``batch`` when the data is the cause."""
        dm = self.trainer.datamodule if self._trainer is not None else None
        cause = nonfinite_input(batch, getattr(dm, f"{split}_dataset", None))
        return error if cause is None else NonFiniteLossError(f"{cause}, so: {error}")

    def training_step(self, batch: dict, batch_idx: int) -> dict:
        # Dropout masks as a pure function of (seed, step, rank): exact resume, any world size.
        torch.manual_seed((self.cfg.seed * 1_000_003 + self.global_step) * 1009 + self.global_rank)
        # With MetricsLog attached the finiteness check happens there, one step later and
        # without blocking the host (``defer_finite_check``); standalone, here.
        loss, terms = self._terms(batch, "train", check_finite=not self.defer_finite_check)
        return {"loss": loss, "terms": {k: v.detach() for k, v in terms.items()}}

    def validation_step(self, batch: dict, batch_idx: int) -> dict:
        loss, terms = self._terms(batch, "val")
        return {"loss": loss.detach(), "terms": {k: v.detach() for k, v in terms.items()}}

    def configure_optimizers(self):
        o = self.cfg.train.optim
        kernel = optimizer_kernel(self.cfg.train.optimizer_kernel, self.device)
        opt = torch.optim.AdamW(
            self.system.parameters(),
            lr=o.lr,
            weight_decay=o.weight_decay,
            betas=tuple(o.betas),
            **{kernel: True},
        )
        total = max(1, int(self.trainer.estimated_stepping_batches))
        warmup = max(1, round(o.warmup_frac * total))
        sched = torch.optim.lr_scheduler.LambdaLR(opt, _lr_lambda(total, warmup, o.min_lr_frac))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}


# ------------------------------------------------------------------------------------- data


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
        return DataLoader(
            SegmentBatches(ds, plan, cache_groups(t.segment_lanes, t.num_workers)),
            batch_size=None,  # the dataset's items are whole batches
            sampler=sampler,
            num_workers=t.num_workers,
            persistent_workers=t.num_workers > 0,
            pin_memory=torch.cuda.is_available(),
            generator=torch.Generator().manual_seed(self.cfg.seed),
        )

    def train_dataloader(self) -> DataLoader:
        if self.cfg.train.loader == "segments":
            return self._segment_loader(self.train_dataset)
        return self._loader(self.train_dataset, train=True)

    def val_dataloader(self) -> DataLoader | list:
        return [] if self.val_dataset is None else self._loader(self.val_dataset, train=False)


# -------------------------------------------------------------------------------- callbacks


class AtomicCheckpointIO(TorchCheckpointIO):
    """Write checkpoints to a temporary name and rename, so no half-written file survives."""

    def save_checkpoint(self, checkpoint: dict, path, storage_options=None) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        get_filesystem(tmp)  # local paths only; remote stores need another plugin
        torch.save(checkpoint, tmp)
        os.replace(tmp, path)


LOGGERS = ("tensorboard", "wandb", "csv", "none")
"""Values of ``train.logger``."""
LOGGER_DIRS = ("tensorboard", "csv", "wandb")
"""Run subdirectories the loggers write (rebuilt from metrics.jsonl at every start)."""


def logger_metrics(row: dict) -> dict[str, float]:
    """A metrics.jsonl row as logger scalars: ``<split>/loss``, ``<split>/<term>``, ``lr``."""
    split, out = row["split"], {}
    for k, v in row.items():
        if k == "loss":
            out[f"{split}/loss"] = v
        elif k.startswith("loss/"):
            out[f"{split}/{k[len('loss/') :]}"] = v
        elif k == "lr":
            out["lr"] = v
    return out


def check_logger(name: str) -> None:
    """Raise ``ValueError`` (one line, what to do) for an unknown ``train.logger`` or one whose
    package is missing; before anything runs."""
    if name not in LOGGERS:
        raise ValueError(f"train.logger must be one of {', '.join(LOGGERS)}, got {name!r}")
    need = {"tensorboard": "tensorboard", "wandb": "wandb"}.get(name)
    if need is not None and importlib.util.find_spec(need) is None:
        hint = "a jepax install has it" if name == "tensorboard" else "optional"
        raise ValueError(
            f"train.logger={name} needs the {need} package (`pip install {need}`; {hint}), "
            "or use train.logger=csv"
        )


def build_loggers(name: str, run_dir: Path) -> list:
    """Lightning's loggers for ``train.logger``, writing into ``run_dir``; their directories
    are emptied first on rank 0 (``MetricsLog`` refills them from metrics.jsonl)."""
    check_logger(name)
    if name == "none":
        return []
    if _env_rank() == 0:
        for sub in LOGGER_DIRS:
            shutil.rmtree(run_dir / sub, ignore_errors=True)
    from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger, WandbLogger

    loggers = [CSVLogger(save_dir=str(run_dir), name="csv", version="")]
    if name == "tensorboard":
        loggers.append(
            TensorBoardLogger(
                save_dir=str(run_dir), name="tensorboard", version="", default_hp_metric=False
            )
        )
    elif name == "wandb":
        loggers.append(WandbLogger(save_dir=str(run_dir / "wandb"), name=run_dir.name))
    return loggers


class MetricsLog(L.Callback):
    """Append one JSON row per optimizer step (and per validation, for ``Validation``) to
    metrics.jsonl.

    Rows: {"split", "step", "epoch", "loss", "loss/<term>"..., "lr"}. Training values are
    averaged over DDP ranks (SIGReg terms are already global). On resume, rows past the
    restored step (written after the last checkpoint) are dropped first.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._pending: tuple | None = None  # the last training step's values, still in flight
        self.last_loss: float | None = None  # the newest training loss written (progress bar)

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        pl_module.defer_finite_check = True

    def _write(self, trainer: L.Trainer, row: dict) -> None:
        self.flush(trainer)  # rows stay in step order: the pending training row goes first
        self._append(trainer, row)

    def _append(self, trainer: L.Trainer, row: dict) -> None:
        if trainer.is_global_zero:
            with self.path.open("a") as f:
                f.write(json.dumps(row) + "\n")
            for logger in trainer.loggers:
                logger.log_metrics(logger_metrics(row), step=row["step"])
                if row["split"] == "val":
                    logger.save()

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if not trainer.is_global_zero:
            return
        keep = []
        if self.path.exists():
            keep = [
                line
                for line in self.path.read_text().splitlines()
                if line.strip() and json.loads(line)["step"] <= trainer.global_step
            ]
            tmp = self.path.with_name(self.path.name + ".tmp")
            tmp.write_text("".join(f"{line}\n" for line in keep))
            os.replace(tmp, self.path)
        # The Lightning loggers mirror metrics.jsonl: started empty (build_loggers), they get
        # the rows kept from earlier invocations first, so a resumed run's curves have no gap
        # and no duplicate steps.
        for logger in trainer.loggers:
            logger.log_hyperparams(OmegaConf.to_container(pl_module.cfg, resolve=True))
            for line in keep:
                row = json.loads(line)
                logger.log_metrics(logger_metrics(row), step=row["step"])
            logger.save()

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.flush(trainer)  # before EpochArtifacts checkpoints: a NaN step is never saved
        for logger in trainer.loggers:
            logger.save()

    def on_save_checkpoint(self, trainer, pl_module, checkpoint) -> None:
        self.flush(trainer)

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.flush(trainer)

    @staticmethod
    def _gather(pl_module, loss: torch.Tensor, terms: dict) -> torch.Tensor:
        vec = torch.stack([loss.float()] + [terms[k].float() for k in terms])
        vec = pl_module.all_gather(vec)
        return vec.mean(0) if vec.ndim == 2 else vec

    @staticmethod
    def _as_row(split: str, step: int, epoch: int, names: list[str], vals: list[float]) -> dict:
        row = {"split": split, "step": step, "epoch": epoch, "loss": vals[0]}
        row.update({f"loss/{k}": v for k, v in zip(names, vals[1:], strict=True)})
        return row

    def _row(self, pl_module, split: str, loss: torch.Tensor, terms: dict, step: int) -> dict:
        vals = self._gather(pl_module, loss, terms).cpu().tolist()
        return self._as_row(split, step, pl_module.current_epoch, list(terms), vals)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        # No host sync in the step: this step's values are copied to the host without
        # blocking and read (and checked for NaN) at the next step, when the copy is long done.
        vec = self._gather(pl_module, outputs["loss"].detach(), outputs["terms"])
        event = None
        if vec.device.type == "cuda":
            host = torch.empty(vec.shape, dtype=vec.dtype, pin_memory=True)
            host.copy_(vec, non_blocking=True)
            event = torch.cuda.Event()
            event.record()
            vec = host
        meta = {
            "step": trainer.global_step,
            "epoch": pl_module.current_epoch,
            "lr": trainer.optimizers[0].param_groups[0]["lr"],
            "names": list(outputs["terms"]),
        }
        previous, self._pending = self._pending, (vec, event, meta, batch, pl_module)
        if previous is not None:
            self._emit(trainer, previous)

    def flush(self, trainer: L.Trainer) -> None:
        """Write the pending training row (checking it is finite) now."""
        pending, self._pending = self._pending, None
        if pending is not None:
            self._emit(trainer, pending)

    def _emit(self, trainer: L.Trainer, pending: tuple) -> None:
        vec, event, meta, batch, pl_module = pending
        if event is not None:
            event.synchronize()
        vals = vec.tolist()
        names = meta["names"]
        if not all(math.isfinite(v) for v in vals[1:]):
            where = f"arm={pl_module.arm.name} train step={meta['step'] - 1}"
            error = nonfinite_error(dict(zip(names, vals[1:], strict=True)), where)
            raise pl_module.explain_nonfinite(error, batch, "train")
        row = self._as_row("train", meta["step"], meta["epoch"], names, vals)
        row["lr"] = meta["lr"]
        self.last_loss = vals[0]
        self._append(trainer, row)


@contextmanager
def _validation_mode(system: torch.nn.Module):
    """Evaluate the training objective on held-out data without touching the training state.

    Dropout off; BatchNorm normalizes with the statistics of the validation batch, as the
    training objective does, and leaves its running statistics alone. (With the running
    statistics, the validation loss of a run still learning fast is 20-400x its training loss:
    they average the last ~10 batches of a representation that has moved since, so the curve
    says nothing until the learning rate has decayed.) SIGReg's call counter is restored, so
    validating never changes the directions training draws next: a run's trajectory does not
    depend on ``val_points``.
    """
    was_training = system.training
    norms = [m for m in system.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    counters = [(m, m.call_number()) for m in system.modules() if isinstance(m, SIGReg)]
    system.eval()
    for m in norms:  # batch statistics, no running-statistics update
        m.train()
        m.track_running_stats = False
    try:
        with torch.no_grad():
            yield
    finally:
        for m in norms:
            m.track_running_stats = True
        for m, calls in counters:
            m.set_call_number(calls)
        system.train(was_training)


def validation_steps(total: int, points: int) -> list[int]:
    """The optimizer steps after which to validate: ``points`` evenly spread, the last = total."""
    return sorted({max(1, round(total * k / points)) for k in range(1, points + 1)})


class LossProgressBar(TQDMProgressBar):
    """Lightning's bar with the newest training loss MetricsLog wrote: a loss logged through
    ``self.log(prog_bar=True)`` would be read on the host every step, a sync per step."""

    def __init__(self, log: MetricsLog) -> None:
        super().__init__()
        self.metrics_log = log

    def get_metrics(self, trainer: L.Trainer, pl_module: L.LightningModule) -> dict:
        metrics = super().get_metrics(trainer, pl_module)
        metrics.pop("v_num", None)
        if self.metrics_log.last_loss is not None:
            metrics["loss"] = f"{self.metrics_log.last_loss:.4g}"
        return metrics


class Validation(L.Callback):
    """Validate at ``validation_steps(budget, train.val_points)`` and log the means as a
    ``split == "val"`` row of metrics.jsonl (averaged over DDP ranks, as training rows are).

    Our own loop rather than Lightning's: validations fall on fixed optimizer steps whatever the
    budget unit (epochs or steps), the last one on the final step, and in ``_validation_mode``.
    """

    def __init__(self, log: MetricsLog, points: int) -> None:
        self.metrics = log
        self.points = points
        self.steps: set[int] = set()
        self.loader = None

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        total = int(trainer.estimated_stepping_batches)
        self.steps = set(validation_steps(total, self.points))
        # One loader for the whole run: its (persistent) workers start once, not per validation.
        dm = trainer.datamodule
        self.loader = None if dm.val_dataset is None else dm.val_dataloader()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if trainer.global_step not in self.steps or self.loader is None:
            return
        sums: dict[str, torch.Tensor] = {}
        n = 0
        with _validation_mode(pl_module.system):
            for vb in self.loader:
                vb = pl_module.transfer_batch_to_device(vb, pl_module.device, 0)
                loss, terms = pl_module._terms(vb, "val")
                for k, v in {"loss": loss, **terms}.items():
                    sums[k] = sums.get(k, 0.0) + v.detach().float()
                n += 1
        if n == 0:
            return
        means = {k: v / n for k, v in sums.items()}
        loss = means.pop("loss")
        row = self.metrics._row(pl_module, "val", loss, means, trainer.global_step)
        self.metrics._write(trainer, row)


def snapshot_steps(budget: int, fractions: Sequence[float]) -> list[int]:
    """The optimizer steps at which ``train.snapshots`` fractions of a ``budget`` fall (each
    rounded, at least 1, before the final step; duplicates dropped)."""
    steps = {min(max(1, round(f * budget)), budget - 1) for f in fractions}
    return sorted(s for s in steps if 0 < s < budget)


def snapshot_dir(run_dir: Path, step: int) -> Path:
    """Where ``train.snapshots`` writes the deployed model of ``step``."""
    return Path(run_dir) / "snapshots" / f"step-{step:06d}"


def cooldown_lrs(lr: float, steps: int) -> list[float]:
    """The learning rates of a cooldown branch: linear from ``lr`` (its first step) to 0 (after
    its last), ``steps`` values."""
    return [lr * (1 - k / steps) for k in range(steps)]


def cooldown_seed(seed: int, step: int) -> int:
    """The seed of the cooldown branch a run of ``seed`` takes at ``step``."""
    return (seed * 1_000_003 + step) * 7919


def cooldown_branch(
    system: TrainingSystem,
    optimizer_state: dict,
    dataset: Dataset,
    *,
    steps: int,
    lr: float,
    batch_size: int,
    weights: dict[str, float],
    seed: int,
    grad_clip: float = 1.0,
    autocast=None,
    num_workers: int = 0,
) -> TrainingSystem:
    """A copy of ``system`` annealed for ``steps`` more optimizer steps (``cooldown_lrs(lr,
    steps)``), continuing from ``optimizer_state`` (an AdamW ``state_dict`` of ``system``'s
    parameters, in order): the model a run would end with had its schedule decayed to zero from
    here (the cooldown of a warmup-stable-decay schedule). Nothing of the caller is changed:
    ``system``, ``optimizer_state`` and the global RNG streams are as they were.

    Args:
        system: the training system (the run's, not a DDP wrapper).
        optimizer_state: ``torch.optim.AdamW.state_dict()`` of the run's optimizer.
        dataset: the training windows; the branch draws ``batch_size`` windows per step
            without replacement (reshuffled when used up) from its own generator seeded with
            ``seed``.
        weights: loss weights of the arm (``JepaxModule.weights``).
        seed: seeds the branch's window order and its dropout masks.
        grad_clip: gradient-norm clipping (the run's; <= 0: none).
        autocast: a context manager factory for the forward pass (the run's precision), or
            None.
        num_workers: DataLoader worker processes of the branch (the run's ``num_workers``).

    Returns:
        the annealed copy (train mode).
    """
    rng = (
        torch.get_rng_state(),
        torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
    )
    branch = copy.deepcopy(system)
    branch.train()
    params = list(branch.parameters())
    opt = torch.optim.AdamW(params)
    opt.load_state_dict(copy.deepcopy(optimizer_state))
    device = params[0].device
    order = torch.Generator().manual_seed(seed)
    if len(dataset) < batch_size:
        raise ValueError(
            f"cooldown branch: {len(dataset)} windows, fewer than a batch of {batch_size}"
        )
    loader = DataLoader(
        dataset,
        batch_size=batch_size,
        shuffle=True,
        drop_last=True,
        generator=order,
        num_workers=num_workers,
        pin_memory=device.type == "cuda",
    )
    batches = iter(loader)
    try:
        for k, step_lr in enumerate(cooldown_lrs(lr, steps)):
            try:
                batch = next(batches)
            except StopIteration:
                batches = iter(loader)
                batch = next(batches)
            batch = move_data_to_device(batch, device)
            torch.manual_seed(seed * 1_000_003 + k)  # dropout masks
            for group in opt.param_groups:
                group["lr"] = step_lr
            with autocast() if autocast is not None else nullcontext():
                terms = compute_terms(branch, batch)
            loss = combine(terms, weights, where=f"cooldown branch step {k + 1}/{steps}")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(params, grad_clip)
            opt.step()
    finally:
        torch.set_rng_state(rng[0])
        if rng[1] is not None:
            torch.cuda.set_rng_state_all(rng[1])
    return branch


class Snapshots(L.Callback):
    """Export the deployed model at ``snapshot_steps(budget, train.snapshots)`` into
    ``snapshot_dir(run, step)`` (rank 0; the files are renamed into place, so a snapshot is
    whole or absent). With ``cooldown`` > 0 the model exported is that of a cooldown branch of
    ``round(cooldown * budget)`` steps from the run's state at the step (``cooldown_branch``).
    A resumed run past a snapshot step keeps the one already written."""

    def __init__(self, run_dir: Path, fractions: Sequence[float], cooldown: float = 0.0) -> None:
        self.run_dir, self.fractions, self.cooldown = run_dir, list(fractions), cooldown
        self.steps: set[int] = set()

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.steps = set(snapshot_steps(int(trainer.estimated_stepping_batches), self.fractions))
        windows, batch = len(trainer.datamodule.train_dataset), pl_module.cfg.train.batch_size
        if self.steps and self.cooldown > 0 and windows < batch:  # before any step, not at s
            raise ValueError(
                f"train.snapshot_cooldown: the cooldown branch draws batches of "
                f"{batch} windows, the training set has {windows}"
            )

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        step = trainer.global_step
        if step not in self.steps or not trainer.is_global_zero:
            return
        budget = int(trainer.estimated_stepping_batches)
        extra = {
            "arm": pl_module.arm.name,
            "step": step,
            "budget_steps": budget,
            "fraction": step / budget,
            "snapshot_of": str(self.run_dir),
            "seed": pl_module.cfg.seed,
        }
        system = pl_module.system
        if self.cooldown > 0:
            steps = max(1, round(self.cooldown * budget))
            optimizer = trainer.optimizers[0]
            lr = float(optimizer.param_groups[0]["lr"])  # the run's next step's (scheduler stepped)
            system = cooldown_branch(
                system,
                optimizer.state_dict(),
                trainer.datamodule.train_dataset,
                steps=steps,
                lr=lr,
                batch_size=pl_module.cfg.train.batch_size,
                weights=pl_module.weights,
                seed=cooldown_seed(pl_module.cfg.seed, step),
                grad_clip=pl_module.cfg.train.grad_clip or 0.0,
                autocast=trainer.precision_plugin.forward_context,
                num_workers=pl_module.cfg.train.num_workers,
            )
            extra.update(cooldown_steps=steps, cooldown_lr=lr, trained_steps=step + steps)
        export_lewm(system.deployed(), snapshot_dir(self.run_dir, step), extra=extra)


class StopOnSignal(L.Callback):
    """Stop at the next batch once a stop signal was received (see `jepax.signals`)."""

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        signals.check()


class EpochArtifacts(L.Callback):
    """At every epoch end (and at the last step of a step budget): rewrite ckpt/last.ckpt,
    export deploy/, honour stop_after_epochs. At the end of every invocation: the training
    record in meta.json (steps done of the budget, finished, the convergence verdict) and
    ``loss_curve.png``."""

    def __init__(self, run_dir: Path, cfg: DictConfig) -> None:
        self.run_dir = run_dir
        self.cfg = cfg

    def _export(self, trainer: L.Trainer, pl_module: JepaxModule) -> None:
        if trainer.is_global_zero:
            budget = int(trainer.estimated_stepping_batches)
            extra = {
                "arm": pl_module.arm.name,
                "epoch": trainer.current_epoch,
                "step": trainer.global_step,
                "budget_steps": budget,
                "finished": trainer.global_step >= budget,
                "run": str(self.run_dir),
                "seed": self.cfg.seed,
            }
            export_lewm(pl_module.system.deployed(), self.run_dir / "deploy", extra=extra)

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: JepaxModule) -> None:
        # weights_only=False: the whole loop state (and no Lightning notice about the default).
        trainer.save_checkpoint(self.run_dir / "ckpt" / "last.ckpt", weights_only=False)
        self._export(trainer, pl_module)
        stop = self.cfg.train.stop_after_epochs
        if stop is not None and trainer.current_epoch + 1 >= stop:
            trainer.should_stop = True

    def on_train_end(self, trainer: L.Trainer, pl_module: JepaxModule) -> None:
        self._export(trainer, pl_module)
        if trainer.is_global_zero:
            write_training_record(
                self.run_dir, trainer.global_step, int(trainer.estimated_stepping_batches), self.cfg
            )


def write_training_record(run_dir: Path, step: int, budget: int, cfg: DictConfig) -> dict:
    """Record how far the run trained and whether it converged (meta.json's ``training``), and
    draw ``loss_curve.png``. Returns the record."""
    rows = read_metrics(run_dir)
    rule = OmegaConf.to_object(cfg.train.convergence)
    verdict = (
        convergence(rows, rule)
        if step >= budget
        else {"converged": None, "rule": "not judged: the run has not finished its budget"}
    )
    record = {"steps": step, "budget_steps": budget, "finished": step >= budget, **verdict}
    meta_path = run_dir / "meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    meta["training"] = record
    tmp = meta_path.with_name("meta.json.tmp")
    tmp.write_text(json.dumps(meta, indent=2))
    os.replace(tmp, meta_path)
    if rows:
        verdict_text = {True: "converged", False: "NOT converged", None: "no verdict"}[
            record["converged"]
        ]
        plot_loss_curve(
            rows,
            run_dir / "loss_curve.png",
            title=f"{cfg.arm} seed {cfg.seed}: {step}/{budget} steps, {verdict_text}",
        )
    return record


# -------------------------------------------------------------------------------- run dir


def git_commit(start: Path | None = None) -> str | None:
    """The commit checked out in the repository holding ``start`` (read from .git, no git)."""
    here = (start or Path(__file__)).resolve()
    for d in [here, *here.parents]:
        git = d / ".git"
        if git.is_file():  # worktree / submodule: "gitdir: <path>"
            git = (d / git.read_text().split(":", 1)[1].strip()).resolve()
        if not git.is_dir():
            continue
        head = (git / "HEAD").read_text().strip()
        if not head.startswith("ref:"):
            return head
        ref = head.split(" ", 1)[1]
        for base in (git, git.parent / "commondir"):
            if (base / ref).is_file():
                return (base / ref).read_text().strip()
        packed = git / "packed-refs"
        if packed.is_file():
            for line in packed.read_text().splitlines():
                if line.endswith(" " + ref):
                    return line.split(" ", 1)[0]
        return None
    return None


def _precision(p: str) -> str:
    if p != "auto":
        return p
    if torch.cuda.is_available() and torch.cuda.is_bf16_supported():
        return "bf16-mixed"
    return "32-true"


def _quiet_lightning() -> None:
    """Lightning's INFO lines (accelerator found, logger tips, "fit stopped") and its pytree
    deprecation notice are noise on a console that shows one progress line per stage."""
    import logging
    import warnings

    for name in ("lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", message=r".*treespec, LeafSpec.*is deprecated")


def _env_rank() -> int:
    for var in ("RANK", "SLURM_PROCID", "LOCAL_RANK"):
        if var in os.environ:
            return int(os.environ[var])
    return 0


def _run_dir(cfg: DictConfig) -> Path:
    if cfg.out:
        return Path(cfg.out)
    if RUN_DIR_ENV in os.environ:  # a DDP child re-launched by Lightning
        return Path(os.environ[RUN_DIR_ENV])
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{stamp}-{cfg.arm}-{cfg.preset}"


@dataclass(frozen=True)
class Derived:
    """A config value a run takes from its inputs rather than from the user's config (the
    action encoder's width from the corpus): kept in the run's resolved record
    (``resolved.yaml``, meta.json ``derived``), never written back into ``config.yaml``."""

    key: str
    """Dotted config key, e.g. ``model.action_dim``."""
    value: Any
    """The value the run is built with."""
    source: str
    """Where the value comes from, in words."""


def apply_derived(cfg: DictConfig, derived: Sequence[Derived] = ()) -> DictConfig:
    """A copy of `cfg` with every derived value set (`cfg` itself is not modified)."""
    out = copy.deepcopy(cfg)
    for d in derived:
        OmegaConf.update(out, d.key, d.value, merge=False)
    return out


def training_identity(cfg: DictConfig) -> dict:
    """What makes a run this run: arm, seed, model sizes and every train setting that changes
    the trajectory (budget, batch, precision, optimiser, loss), as a plain dict."""
    c = OmegaConf.to_container(cfg, resolve=True)
    train_keys = {k: v for k, v in c["train"].items() if k not in HARDWARE_KEYS}
    return {"arm": c["arm"], "seed": c["seed"], "model": c["model"], "train": train_keys}


def check_run_dir(run_dir: Path, cfg: DictConfig, corpus_fingerprint: str | None) -> None:
    """Refuse, before anything is written, to continue a run made with another corpus or
    another training config in ``run_dir`` (one line naming what differs and what to do)."""
    meta = run_dir / "meta.json"
    # What the run was built from (runs written before resolved.yaml saved it as config.yaml).
    old_cfg = next(
        (p for p in (run_dir / "resolved.yaml", run_dir / "config.yaml") if p.is_file()),
        run_dir / "config.yaml",
    )
    how = f"use another out=, or delete {run_dir} to start it over"
    if old_cfg.is_file():
        try:
            old = training_identity(resolve_config(OmegaConf.load(old_cfg)))
        except Exception as e:  # noqa: BLE001 - any unreadable config is a foreign directory
            raise RunMismatchError(
                f"{old_cfg}: not a readable jepax run config ({e}); {how}"
            ) from None
        a, b = flatten(old), flatten(training_identity(cfg))
        diff = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
        if diff:
            shown = ", ".join(f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in diff[:4])
            more = f" and {len(diff) - 4} more" if len(diff) > 4 else ""
            raise RunMismatchError(f"{run_dir} is a run of another config ({shown}{more}); {how}")
    if corpus_fingerprint and meta.is_file():
        try:
            old_fp = json.loads(meta.read_text()).get("corpus_fingerprint")
        except ValueError:
            old_fp = None
        if old_fp and old_fp != corpus_fingerprint:
            raise RunMismatchError(
                f"{run_dir} was trained on corpus {old_fp}, not this one ({corpus_fingerprint}); "
                f"{how}"
            )


def train(
    cfg: RunConfig | DictConfig | dict,
    train_dataset: Dataset,
    val_dataset: Dataset | None = None,
    corpus_fingerprint: str | None = None,
    derived: Sequence[Derived] = (),
) -> Path:
    """Train one arm and return its run directory.

    Args:
        cfg: the run config (e.g. from ``compose_config``).
        train_dataset: window-dict dataset of the training split (for ``shuffle``, already
            re-paired with the partner episodes).
        val_dataset: window-dict dataset of the validation split, or None.
        corpus_fingerprint: ``jepax.identity.corpus_fingerprint`` of the corpus the datasets
            read; recorded in meta.json, and a run of another corpus in the directory is refused.
        derived: values taken from the inputs (``Derived``); the run is built from `cfg` with
            them applied, `cfg` itself is saved as config.yaml.

    Returns:
        The run directory (see the module docstring for its layout).

    Raises:
        RunMismatchError: the directory holds a run of another corpus or config (and
            ``train.resume`` is true); nothing is written then.
    """
    composed = resolve_config(cfg)
    cfg = resolve_config(apply_derived(composed, derived))
    run_dir = _run_dir(cfg).resolve()
    args = (cfg, run_dir, train_dataset, val_dataset, corpus_fingerprint, composed, derived)
    if _env_rank() != 0:  # DDP children write into the directory their rank 0 holds
        return _train(*args)
    check_kind(run_dir, "run", "jepax train")  # never into a corpus, an experiment, an export
    with DirLock(run_dir):
        if cfg.train.resume:
            check_run_dir(run_dir, cfg, corpus_fingerprint)
        return _train(*args)


def _train(
    cfg, run_dir: Path, train_dataset, val_dataset, corpus_fingerprint, composed, derived
) -> Path:
    """`train` once the run directory is held: `cfg` is what the run is built from, `composed`
    the user's config (config.yaml), `derived` what turns one into the other."""
    os.environ[RUN_DIR_ENV] = str(run_dir)
    ckpt = run_dir / "ckpt" / "last.ckpt"
    resume = ckpt if cfg.train.resume and ckpt.is_file() else None
    rank0 = _env_rank() == 0
    if rank0:
        claim_dir(run_dir, "run", "jepax train")
        if resume is None and (run_dir / "metrics.jsonl").exists():
            (run_dir / "metrics.jsonl").unlink()  # a fresh start owns the directory
        OmegaConf.save(composed, run_dir / "config.yaml")
        OmegaConf.save(cfg, run_dir / "resolved.yaml")
        meta_path = run_dir / "meta.json"
        meta = json.loads(meta_path.read_text()) if resume and meta_path.exists() else {}
        meta.update(
            seed=cfg.seed,
            arm=cfg.arm,
            preset=cfg.preset,
            corpus_fingerprint=corpus_fingerprint or meta.get("corpus_fingerprint"),
            git_commit=git_commit(),
            torch=torch.__version__,
            lightning=L.__version__,
            derived={
                d.key: {
                    "value": d.value,
                    "composed": OmegaConf.select(composed, d.key),
                    "source": d.source,
                }
                for d in derived
            },
        )
        meta.setdefault("started", [])
        meta["started"].append({"time": time.strftime("%Y-%m-%dT%H:%M:%S"), "resume": bool(resume)})
        (run_dir / "meta.json").write_text(json.dumps(meta, indent=2))
        print(f"[jepax] run dir: {run_dir}" + (f" (resuming {ckpt})" if resume else ""))

    _quiet_lightning()
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    module = JepaxModule(cfg)
    t = cfg.train
    log = MetricsLog(run_dir / "metrics.jsonl")
    trainer = L.Trainer(
        max_epochs=-1 if t.steps else t.epochs,
        max_steps=t.steps or -1,
        accelerator=t.accelerator,
        devices=t.devices,
        num_nodes=t.num_nodes,
        strategy=t.strategy,
        precision=_precision(t.precision),
        gradient_clip_val=t.grad_clip,
        sync_batchnorm=t.sync_batchnorm,
        callbacks=[
            log,
            Validation(log, t.val_points),
            EpochArtifacts(run_dir, cfg),
            Snapshots(run_dir, t.snapshots, t.snapshot_cooldown),
            StopOnSignal(),
            *([LossProgressBar(log)] if t.progress else []),
        ],
        plugins=[AtomicCheckpointIO()],
        logger=build_loggers(t.logger, run_dir) or False,
        enable_checkpointing=False,
        enable_model_summary=False,
        enable_progress_bar=t.progress,
        log_every_n_steps=1,  # only MetricsLog writes to the loggers; this silences a notice
        num_sanity_val_steps=0,
        limit_val_batches=0,  # validation is the Validation callback's, at fixed steps
        use_distributed_sampler=False,  # WindowDataModule builds rank-aware samplers itself
        default_root_dir=str(run_dir),
    )
    dm = WindowDataModule(train_dataset, val_dataset, cfg)
    trainer.fit(module, datamodule=dm, ckpt_path=str(resume) if resume else None)
    return run_dir
