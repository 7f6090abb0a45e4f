"""Training: one LightningModule for every arm, and the trainer assembly.

Usage (what ``jepax train`` does)::

    from jepax.train import compose_config, train
    cfg = compose_config("smoke", ["arm=jepax", "out=runs/demo"])
    run_dir = train(cfg, train_dataset, val_dataset)   # any Dataset of window dicts

    # command line: jepax train arm=jepax data=<corpus> preset=tiny out=runs/jepax-tiny
    #               jepax train ... train.devices=4 train.num_nodes=2        (Lightning DDP)

``train`` takes any ``torch.utils.data.Dataset`` whose items are the window dict of
``jepax.data.batch``; ``train_on_corpus(cfg)`` is ``jepax train``'s entry, which builds them from
the corpus ``cfg.data``: ``WindowDataset(corpus, split=..., history=cfg.model.history,
partner=<derangement> if get_arm(cfg.arm).partner else None)`` (``corpus_datasets``).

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

The submodules, each importing only the ones listed before it:

    config.py     RunConfig / TrainConfig / OptimConfig, compose_config, resolve_config and the
                  values it accepts (LOADERS, optimizer_kernel, check_logger), Derived,
                  apply_derived, training_identity
    module.py     JepaxModule (the LightningModule), its schedule, compiled_modules
    data.py       WindowDataModule; a corpus's datasets (corpus_datasets) and derived values
                  (derived_from_corpus)
    rundir.py     the run directory: where it is, write_training_record, check_run_dir, the
                  process settings (rank, precision, quiet Lightning)
    callbacks.py  MetricsLog and the loggers, Validation, the progress bar, EpochArtifacts,
                  AtomicCheckpointIO, StopOnSignal
    snapshots.py  snapshot steps and directories, the cooldown branch and its batches, Snapshots
    trainer.py    train (the trainer assembly) and train_on_corpus

Everything is imported here, so ``from jepax.train import <name>`` reads any of them; patch a
name where it is used (``jepax.train.trainer.train`` is what ``train_on_corpus`` calls).
"""

from jepax.train.callbacks import (
    LOGGER_DIRS,
    AtomicCheckpointIO,
    EpochArtifacts,
    LossProgressBar,
    MetricsLog,
    StopOnSignal,
    Validation,
    build_loggers,
    logger_metrics,
    validation_steps,
)
from jepax.train.callbacks import _validation_mode as _validation_mode
from jepax.train.config import (
    HARDWARE_KEYS,
    LOADERS,
    LOGGERS,
    OPTIMIZER_KERNELS,
    Derived,
    OptimConfig,
    RunConfig,
    TrainConfig,
    apply_derived,
    check_logger,
    compose_config,
    epoch_budget,
    optimizer_kernel,
    register_configs,
    resolve_config,
    training_identity,
)
from jepax.train.data import WindowDataModule, corpus_datasets, derived_from_corpus
from jepax.train.module import JepaxModule, compiled_modules
from jepax.train.rundir import RUN_DIR_ENV, check_run_dir, write_training_record
from jepax.train.rundir import _precision as _precision
from jepax.train.snapshots import (
    Snapshots,
    cooldown_batches,
    cooldown_branch,
    cooldown_lrs,
    cooldown_seed,
    snapshot_dir,
    snapshot_steps,
)
from jepax.train.trainer import train, train_on_corpus

__all__ = [
    "LOGGER_DIRS",
    "AtomicCheckpointIO",
    "EpochArtifacts",
    "LossProgressBar",
    "MetricsLog",
    "StopOnSignal",
    "Validation",
    "build_loggers",
    "logger_metrics",
    "validation_steps",
    "HARDWARE_KEYS",
    "LOADERS",
    "LOGGERS",
    "OPTIMIZER_KERNELS",
    "Derived",
    "OptimConfig",
    "RunConfig",
    "TrainConfig",
    "apply_derived",
    "check_logger",
    "compose_config",
    "epoch_budget",
    "optimizer_kernel",
    "register_configs",
    "resolve_config",
    "training_identity",
    "WindowDataModule",
    "corpus_datasets",
    "derived_from_corpus",
    "JepaxModule",
    "compiled_modules",
    "RUN_DIR_ENV",
    "check_run_dir",
    "write_training_record",
    "Snapshots",
    "cooldown_batches",
    "cooldown_branch",
    "cooldown_lrs",
    "cooldown_seed",
    "snapshot_dir",
    "snapshot_steps",
    "train",
    "train_on_corpus",
]
