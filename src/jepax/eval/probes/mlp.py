"""The probe network shared by the forecast, rank and decode probes, and its training loop.

Appendix C: "a three-layer MLP of width 512 with GELU activations", trained with AdamW. We read
"three-layer" as three linear layers (in -> 512 -> 512 -> out, GELU between); ``depth`` sets the
number of linear layers.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable

import torch
from torch import nn

from jepax.eval.probes.config import ResolvedFit


class MLP(nn.Module):
    """``depth`` linear layers with GELU between them (none after the last).

    Args:
        d_in: input features.
        d_out: output features.
        width: hidden width.
        depth: number of linear layers (>= 2).
        generator: draws the initial weights (see :func:`init_mlp`).
    """

    def __init__(
        self, d_in: int, d_out: int, width: int, depth: int, generator: torch.Generator
    ) -> None:
        super().__init__()
        dims = [d_in] + [width] * (depth - 1) + [d_out]
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(dims[:-1], dims[1:], strict=True)):
            layers.append(nn.Linear(a, b))
            if i < depth - 1:
                layers.append(nn.GELU())
        self.net = nn.Sequential(*layers)
        init_mlp(self, generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, d_in) -> (B, d_out)."""
        return self.net(x)


def init_mlp(module: nn.Module, generator: torch.Generator) -> None:
    """All weight initialisation of the probes, in one place.

    PyTorch's default ``nn.Linear`` distribution (weights and biases uniform in
    ±1/sqrt(fan_in)), but drawn from ``generator`` so that a probe seed fixes the
    initialisation without touching the global RNG. Both heads use the same initialisation.
    """
    for m in module.modules():
        if isinstance(m, nn.Linear):
            bound = 1.0 / math.sqrt(m.in_features)
            with torch.no_grad():
                nn.init.uniform_(m.weight, -bound, bound, generator=generator)
                nn.init.uniform_(m.bias, -bound, bound, generator=generator)


def train_probe(
    model: nn.Module,
    loss_fn: Callable[[torch.Tensor], torch.Tensor],
    n_items: int,
    fit: ResolvedFit,
    generator: torch.Generator,
    *,
    progress: bool = False,
    label: str = "probe",
) -> dict:
    """Fit ``model`` by AdamW on minibatches drawn uniformly with replacement.

    Args:
        model: the probe (its parameters are optimised).
        loss_fn: maps a (B,) long tensor of item indices to a scalar loss.
        n_items: number of training items (indices are drawn from [0, n_items)).
        fit: steps, batch, lr, weight decay and schedule (cosine decay to 0 or constant).
        generator: draws the minibatch indices.
        progress: print the running loss to stderr about every tenth of the steps.
        label: prefix of the progress lines.

    Returns:
        ``{"final_loss": mean loss of the last min(100, steps) steps, "train_s": seconds}``.

    Raises:
        FloatingPointError: the loss became NaN or inf.
    """
    if n_items < 1:
        raise ValueError(f"{label}: no training items")
    opt = torch.optim.AdamW(model.parameters(), lr=fit.lr, weight_decay=fit.weight_decay)
    sched = None
    if fit.cosine:
        sched = torch.optim.lr_scheduler.LambdaLR(
            opt, lambda s: 0.5 * (1.0 + math.cos(math.pi * min(s, fit.steps) / fit.steps))
        )
    model.train()
    tail: list[float] = []
    every = max(1, fit.steps // 10)
    t0 = time.perf_counter()
    for step in range(fit.steps):
        idx = torch.randint(n_items, (fit.batch,), generator=generator)
        loss = loss_fn(idx)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if sched is not None:
            sched.step()
        value = float(loss.detach())
        if not math.isfinite(value):
            raise FloatingPointError(f"{label}: loss is {value} at step {step}")
        tail.append(value)
        if len(tail) > 100:
            tail.pop(0)
        if progress and ((step + 1) % every == 0 or step + 1 == fit.steps):
            el = time.perf_counter() - t0
            print(
                f"{label}: step {step + 1}/{fit.steps} loss {sum(tail) / len(tail):.4g} "
                f"({el:.0f}s, ~{el / (step + 1) * (fit.steps - step - 1):.0f}s left)",
                file=sys.stderr,
                flush=True,
            )
    model.eval()
    return {"final_loss": sum(tail) / len(tail), "train_s": time.perf_counter() - t0}
