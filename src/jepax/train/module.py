"""The LightningModule: the training system of any arm (`JepaxModule`), its AdamW and
warmup-cosine schedule (`_lr_lambda`, `optimizer_kernel`), and the modules ``train.compile``
compiles (`compiled_modules`)."""

from __future__ import annotations

import lightning as L
import torch
from omegaconf import DictConfig, OmegaConf

from jepax.data.windows import nonfinite_input
from jepax.objectives import (
    NonFiniteLossError,
    TrainingSystem,
    combine,
    compute_terms,
    get_arm,
    loss_weights,
)
from jepax.train.config import optimizer_kernel, resolve_config


def _lr_lambda(total: int, warmup: int, min_frac: float):
    import math

    def f(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        progress = min(1.0, (step - warmup) / max(1, total - warmup))
        return min_frac + (1 - min_frac) * 0.5 * (1 + math.cos(math.pi * progress))

    return f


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
