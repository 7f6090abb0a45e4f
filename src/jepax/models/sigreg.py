"""SIGReg: the sketched isotropic-Gaussian regularizer of LeJEPA, as LeWM uses it.

For latents z (T, N, D), draw P random unit directions a_p, and for every time row and direction
compare the empirical characteristic function of the projections x = z a_p with that of N(0, 1)
by the Epps-Pulley statistic

    EP = N * integral |phi_N(t) - exp(-t^2/2)|^2 exp(-t^2/2) dt,
    phi_N(t) = 1/N sum_n exp(i t x_n),

integrated by the trapezoid rule on ``knots`` points in [0, t_max] (the integrand is even, so
the weights are doubled instead of integrating over [-t_max, t_max]). The loss is EP averaged over
directions and time rows. Defaults (17 knots on [0, 3], 1024 directions) are LeJEPA's and LeWM's.

Distributed training. The statistic is a function of the *global* batch: the per-rank sums of
cos(t x) and sin(t x) and the per-rank sample counts are all-reduced before the squared error is
formed, so N is the global batch and 2 ranks give exactly the value of one process on the
concatenated batch. The all-reduce is differentiable (``torch.distributed.nn``): its backward
sums the (identical) upstream gradients of every rank, so each rank receives world_size times
the gradient of its own samples, which DDP's gradient averaging turns back into the exact global
gradient. The directions must be the same on every rank: they are drawn on the CPU from a
``torch.Generator`` seeded with (seed, call counter); the counter is a buffer advanced once per
call, identical on all ranks (every rank makes the same calls) and saved in checkpoints, so a
resumed run draws the same directions an uninterrupted one would.

No host synchronisation per call: the counter is mirrored in a Python int (read from the buffer
once, after construction or a state load), the directions are copied to the device from pinned
memory without blocking, and the sample count is filled on the device.
"""

from __future__ import annotations

import torch
import torch.distributed as dist
from torch import nn


def _distributed() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def _all_reduce_sum(x: torch.Tensor) -> torch.Tensor:
    """Differentiable all-reduce (sum) when a process group is running, else the identity."""
    if not _distributed():
        return x
    from torch.distributed.nn.functional import all_reduce

    return all_reduce(x, op=dist.ReduceOp.SUM)


class _ECFSums(torch.autograd.Function):
    """Sums over the samples of cos(t x) and sin(t x): the empirical characteristic function's
    real and imaginary parts, unnormalised.

    Forward: x (T, N, P), t (K,) -> (2, T, P, K) = [sum_n cos(t_k x_n), sum_n sin(t_k x_n)].
    Autograd through ``(x[..., None] * t).cos().sum(1)`` would evaluate the sine and cosine of
    the (T, N, P, K) arguments again in the backward pass (d cos = -sin, d sin = cos); here both
    are kept from the forward, which halves the transcendental work, the largest elementwise
    cost of a small model's training step (measured in docs/results.md). Same value; the gradient
    equals autograd's up to float rounding (tests/models/test_sigreg.py).
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        xt = x.unsqueeze(-1) * t  # (T, N, P, K)
        cos, sin = xt.cos(), xt.sin()
        ctx.save_for_backward(cos, sin, t)
        return torch.stack([cos.sum(dim=1), sin.sum(dim=1)])

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        cos, sin, t = ctx.saved_tensors
        # d/dx_n sum_k [g_c,k cos(t_k x_n) + g_s,k sin(t_k x_n)]
        #     = sum_k t_k [g_s,k cos(t_k x_n) - g_c,k sin(t_k x_n)]
        g_cos, g_sin = (g.unsqueeze(1) * t for g in grad)  # (T, 1, P, K) each
        return (cos * g_sin - sin * g_cos).sum(dim=-1), None


class SIGReg(nn.Module):
    """Sketched isotropic Gaussian regularizer (Epps-Pulley over random 1-D projections).

    Args:
        knots: integration points on [0, t_max] (LeJEPA: 17).
        num_proj: random unit directions per call (LeJEPA: 1024).
        t_max: upper end of the integration range (LeJEPA: 3).
        seed: base seed of the direction generator.
    """

    def __init__(
        self, knots: int = 17, num_proj: int = 1024, t_max: float = 3.0, seed: int = 0
    ) -> None:
        super().__init__()
        self.num_proj = num_proj
        self.seed = seed
        t = torch.linspace(0.0, t_max, knots, dtype=torch.float64)
        dt = t_max / (knots - 1)
        trapezoid = torch.full((knots,), 2 * dt, dtype=torch.float64)
        trapezoid[[0, -1]] = dt
        phi = torch.exp(-0.5 * t.square())  # characteristic function of N(0, 1)
        self.register_buffer("t", t.float(), persistent=False)
        self.register_buffer("phi", phi.float(), persistent=False)
        self.register_buffer("weights", (trapezoid * phi).float(), persistent=False)
        # Number of calls so far: selects the directions of the next call (see module docstring).
        self.register_buffer("calls", torch.zeros((), dtype=torch.long))
        self._calls_host: int | None = 0  # mirror of ``calls``; None: read the buffer once

    def call_number(self) -> int:
        """The number of calls so far (the index of the next call's directions)."""
        if self._calls_host is None:
            self._calls_host = int(self.calls.item())  # once, after a state load
        return self._calls_host

    def set_call_number(self, n: int) -> None:
        """Set the call counter (buffer and host mirror), e.g. to undo validation calls."""
        self.calls.fill_(n)
        self._calls_host = int(n)

    def _load_from_state_dict(self, *args, **kwargs) -> None:
        super()._load_from_state_dict(*args, **kwargs)
        self._calls_host = None  # the loaded buffer is the truth; read it at the next call

    def directions(self, dim: int, call: int) -> torch.Tensor:
        """The (dim, num_proj) unit directions of call number ``call`` (same on every rank)."""
        g = torch.Generator(device="cpu")
        g.manual_seed(self.seed * 1_000_003 + call)
        a = torch.randn(dim, self.num_proj, generator=g)
        return a / a.norm(dim=0, keepdim=True)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """The SIGReg loss of a batch of latents.

        Args:
            z: (T, N, D) latents; the statistic is computed over the N samples of every time
                row separately (over the global N under DDP), then averaged over the time rows
                and the directions.

        Returns:
            Scalar loss (float32). Gaussian latents give O(1) values; collapsed ones grow
            linearly with the global batch size.
        """
        assert z.ndim == 3, f"SIGReg expects (T, N, D) latents, got {tuple(z.shape)}"
        call = self.call_number()
        self.calls += 1
        self._calls_host = call + 1
        a = self.directions(z.shape[-1], call)
        if z.device.type == "cuda":  # pinned host memory: the copy does not block the host
            a = a.pin_memory()
        a = a.to(z.device, non_blocking=True)
        # cos/sin of large arguments are meaningless in bf16: always compute in float32.
        with torch.autocast(device_type=z.device.type, enabled=False):
            x = z.float() @ a  # (T, N, P)
            sums = _ECFSums.apply(x, self.t)  # (2, T, P, K): sums of cos and sin over N
            n = x.new_full((), float(z.shape[1]))  # a fill on the device, not a host copy
            stacked = _all_reduce_sum(sums)
            n = _all_reduce_sum(n)
            cos_mean, sin_mean = stacked[0] / n, stacked[1] / n
            err = (cos_mean - self.phi).square() + sin_mean.square()  # (T, P, K)
            statistic = (err @ self.weights) * n  # (T, P)
            return statistic.mean()
