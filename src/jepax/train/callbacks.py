"""The trainer's callbacks and loggers: metrics.jsonl and the Lightning loggers that mirror it
(`MetricsLog`, `build_loggers`), validation at fixed optimizer steps (`Validation`,
`_validation_mode`), the progress bar, the per-epoch checkpoint, deploy/ export and training
record (`EpochArtifacts`, `AtomicCheckpointIO`), and stopping on a signal (`StopOnSignal`)."""

from __future__ import annotations

import json
import math
import os
import shutil
from contextlib import contextmanager
from pathlib import Path

import lightning as L
import torch
from lightning.fabric.utilities.cloud_io import get_filesystem
from lightning.pytorch.callbacks import TQDMProgressBar
from lightning.pytorch.plugins.io import TorchCheckpointIO
from omegaconf import DictConfig, OmegaConf

from jepax import signals
from jepax.models.lewm_interop import export_lewm
from jepax.models.sigreg import SIGReg
from jepax.objectives import nonfinite_error
from jepax.train.config import check_logger
from jepax.train.module import JepaxModule
from jepax.train.rundir import _env_rank, write_training_record


class AtomicCheckpointIO(TorchCheckpointIO):
    """Write checkpoints to a temporary name and rename, so no half-written file survives."""

    def save_checkpoint(self, checkpoint: dict, path, storage_options=None) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        get_filesystem(tmp)  # local paths only; remote stores need another plugin
        torch.save(checkpoint, tmp)
        os.replace(tmp, path)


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
