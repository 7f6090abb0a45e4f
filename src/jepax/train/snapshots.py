"""Snapshots of the deployed model during a run (``train.snapshots``): the steps they fall on
(`snapshot_steps`), where they go (`snapshot_dir`), the annealed cooldown branch each may get
first (`cooldown_branch`, `cooldown_lrs`, `cooldown_seed`, its batches `cooldown_batches`), and
the callback (`Snapshots`)."""

from __future__ import annotations

import copy
from collections.abc import Iterator, Sequence
from contextlib import nullcontext
from pathlib import Path

import lightning as L
import torch
from lightning.pytorch.utilities import move_data_to_device
from torch.utils.data import DataLoader, Dataset

from jepax.data.runs import RunPlan, passes, run_loader
from jepax.data.windows import WindowDataset
from jepax.models.lewm_interop import export_lewm
from jepax.objectives import TrainingSystem, combine, compute_terms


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


def cooldown_batches(
    dataset: Dataset,
    batch_size: int,
    seed: int,
    *,
    window_run: int = 1,
    num_workers: int = 0,
    pin_memory: bool = False,
) -> Iterator[dict[str, torch.Tensor]]:
    """The endless batches of a cooldown branch, in the layout of the run's own
    (``train.window_run``), from generators seeded with ``seed`` only (the global RNG streams
    are not drawn from).

    ``window_run`` = 1: ``batch_size`` windows per batch without replacement, reshuffled when
    used up (a ``DataLoader`` with ``shuffle=True``, ``drop_last=True`` and its own generator
    seeded with ``seed``, iterated again at every pass). k > 1: the run loader's batches
    (``jepax.data.runs``): ``RunPlan(dataset.index, batch_size, k, seed)``, its epochs 0, 1,
    ... in turn, each batch ``batch_size / k`` runs of k consecutive windows of one episode in
    the run layout (``frames`` + ``frame_index``).

    Args:
        dataset: the training windows (for k > 1 a ``WindowDataset``).
        batch_size: windows per batch (for k > 1 a multiple of k).
        seed: seeds the window order (``cooldown_seed``).
        window_run: k, the windows per run (``train.window_run``).
        num_workers: DataLoader worker processes.
        pin_memory: pin the batches (for a CUDA device).
    """
    if len(dataset) < batch_size:
        raise ValueError(
            f"cooldown branch: {len(dataset)} windows, fewer than a batch of {batch_size}"
        )
    if window_run > 1:
        if not isinstance(dataset, WindowDataset):
            raise ValueError(
                f"cooldown branch: train.window_run={window_run} reads a corpus (a "
                f"WindowDataset); this training set is a {type(dataset).__name__}"
            )
        plan = RunPlan(dataset.index, batch_size, window_run, seed)
        loader = run_loader(
            dataset, plan, seed=seed, num_workers=num_workers, pin_memory=pin_memory
        )
    else:
        order = torch.Generator().manual_seed(seed)
        loader = DataLoader(
            dataset,
            batch_size=batch_size,
            shuffle=True,
            drop_last=True,
            generator=order,
            num_workers=num_workers,
            pin_memory=pin_memory,
        )
    return passes(loader)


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
    window_run: int = 1,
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
            (``cooldown_batches``: without replacement, reshuffled when used up, from its own
            generator seeded with ``seed``; for ``window_run`` > 1 in runs of consecutive
            windows, as the run's loader does).
        weights: loss weights of the arm (``JepaxModule.weights``).
        seed: seeds the branch's window order and its dropout masks.
        grad_clip: gradient-norm clipping (the run's; <= 0: none).
        autocast: a context manager factory for the forward pass (the run's precision), or
            None.
        num_workers: DataLoader worker processes of the branch (the run's ``num_workers``).
        window_run: the run's ``train.window_run`` (1: single windows).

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
    batches = cooldown_batches(
        dataset,
        batch_size,
        seed,
        window_run=window_run,
        num_workers=num_workers,
        pin_memory=device.type == "cuda",
    )
    try:
        for k, step_lr in enumerate(cooldown_lrs(lr, steps)):
            batch = move_data_to_device(next(batches), device)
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
        batches.close()  # the loader's workers, if any, stop here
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
                window_run=pl_module.cfg.train.window_run,
            )
            extra.update(cooldown_steps=steps, cooldown_lr=lr, trained_steps=step + steps)
        export_lewm(system.deployed(), snapshot_dir(self.run_dir, step), extra=extra)
