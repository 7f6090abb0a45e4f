"""The trainer assembly: `train` (one arm on any window datasets, into its run directory) and
`train_on_corpus` (the same on a corpus directory, its datasets built here: what ``jepax
train`` calls)."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import lightning as L
import torch
from omegaconf import DictConfig, OmegaConf
from torch.utils.data import Dataset

from jepax.data.corpus import open_corpus
from jepax.dirkind import check_kind, claim_dir
from jepax.errors import UsageError
from jepax.identity import corpus_fingerprint, git_commit
from jepax.locks import DirLock
from jepax.train.callbacks import (
    AtomicCheckpointIO,
    EpochArtifacts,
    LossProgressBar,
    MetricsLog,
    StopOnSignal,
    Validation,
    build_loggers,
)
from jepax.train.config import Derived, RunConfig, apply_derived, resolve_config
from jepax.train.data import WindowDataModule, corpus_datasets, derived_from_corpus
from jepax.train.module import JepaxModule
from jepax.train.rundir import (
    RUN_DIR_ENV,
    _env_rank,
    _precision,
    _quiet_lightning,
    _run_dir,
    check_run_dir,
)
from jepax.train.snapshots import Snapshots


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


def train_on_corpus(
    cfg: RunConfig | DictConfig | dict, default_out: Callable[[str], str] | None = None
) -> Path:
    """`train` on the corpus ``cfg.data``: what ``jepax train`` does, console lines included.

    Checks the config and the corpus (`UsageError`, one line), takes the corpus's derived
    values (`derived_from_corpus`), builds the training and validation windows
    (`corpus_datasets`) and trains.

    Args:
        cfg: the run config (e.g. from ``compose_config``); ``data`` names the corpus.
        default_out: names the run directory when ``out`` is not set, from the kind
            ``train-<arm>`` (the commands' ``runs/<kind>-<time>``); None: `train`'s own
            default.

    Returns:
        The run directory.
    """
    try:
        cfg = resolve_config(cfg)
    except ValueError as e:
        raise UsageError(f"jepax train: {e}") from None
    if not cfg.data:
        raise UsageError("jepax train needs data=<corpus dir> (made by `jepax collect`)")
    manifest = open_corpus(Path(cfg.data))
    if manifest["image_size"] != cfg.model.vision.image_size:
        raise UsageError(
            f"corpus {cfg.data} has {manifest['image_size']} px frames but the model expects "
            f"{cfg.model.vision.image_size} px (model.vision.image_size); collect with the same "
            "preset or override one of them"
        )
    derived = derived_from_corpus(cfg, manifest)
    for d in derived:
        print(f"jepax train: {d.key} {OmegaConf.select(cfg, d.key)} -> {d.value} ({d.source})")
    train_ds, val_ds = corpus_datasets(cfg, manifest)
    if not cfg.out:
        cfg.out = default_out(f"train-{cfg.arm}") if default_out else str(_run_dir(cfg))
    print(
        f"jepax train: arm={cfg.arm} preset={cfg.preset} data={cfg.data} "
        f"({len(train_ds)} train / {len(val_ds)} val windows) -> {cfg.out}"
    )
    return train(
        cfg, train_ds, val_ds, corpus_fingerprint=corpus_fingerprint(manifest), derived=derived
    )
