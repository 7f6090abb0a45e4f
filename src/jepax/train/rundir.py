"""The run directory: where it is (`_run_dir`, `RUN_DIR_ENV`), the training record written at
the end of every invocation (`write_training_record`: meta.json ``training`` and
``loss_curve.png``), the refusal of a directory holding another run (`check_run_dir`), and the
process settings a run starts with (`_env_rank`, `_precision`, `_quiet_lightning`)."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from jepax.curves import convergence, plot_loss_curve, read_metrics
from jepax.identity import RunMismatchError, flatten
from jepax.train.config import resolve_config, training_identity

RUN_DIR_ENV = "JEPAX_RUN_DIR"
"""Set by rank 0 so that DDP processes re-launched by Lightning write to the same run dir."""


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
