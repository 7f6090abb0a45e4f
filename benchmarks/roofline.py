"""How close a step is to what the machine can do: its counted FLOPs, the FLOP/s it achieves,
and that rate as a fraction of the machine's measured peak.

    from roofline import count_flops, measured_peak, roofline
    flops = count_flops(lambda: step(batch))        # one call, FLOPs counted, not timed
    peak = measured_peak(device)                    # a large matmul on the same threads, now
    row.update(roofline(flops, seconds_per_step, peak))

FLOPs are those `torch.utils.flop_counter.FlopCounterMode` counts: matrix products,
convolutions and attention (forward and, where the call runs it, backward); elementwise work
(norms, activations, the optimizer's update) is not counted, so the fraction is that of the
matrix units' work, the part a faster kernel could speed up. The peak is measured, not taken
from a datasheet: the best of a few square `torch.matmul` of side `size` on the device (fp32 on
a CPU, bf16 on a GPU, where the training step runs under bf16 autocast), in the same process and
with the same threads as the step, so a shared or throttled machine lowers both alike.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import torch
from torch.utils.flop_counter import FlopCounterMode, sdpa_backward_flop, sdpa_flop

_aten = torch.ops.aten


def _as_registered(formula: Callable) -> Callable:
    """A formula of torch's own registry (already taking tensors to shapes) as a custom entry:
    marked raw so that FlopCounterMode does not wrap it a second time."""

    def count(*args, **kwargs):
        return formula(*args, **kwargs)

    count._get_raw = True  # type: ignore[attr-defined]
    return count


CPU_ATTENTION = {
    # PyTorch's counter knows the CUDA attention kernels but not the CPU flash kernel that
    # `scaled_dot_product_attention` dispatches to here: the same formulas, by argument order
    # (forward: query, key, value, ...; backward: grad_out, query, key, value, ...).
    _aten._scaled_dot_product_flash_attention_for_cpu: _as_registered(sdpa_flop),
    _aten._scaled_dot_product_flash_attention_for_cpu_backward: _as_registered(sdpa_backward_flop),
}


def count_flops(fn: Callable[[], object]) -> int:
    """FLOPs of one call of ``fn`` (it runs once, untimed: call it after the warm-up)."""
    with FlopCounterMode(display=False, custom_mapping=CPU_ATTENTION) as counter:
        fn()
    return int(counter.get_total_flops())


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def measured_peak(
    device: torch.device, size: int | None = None, repeats: int = 5
) -> dict[str, float | int | str]:
    """{"flops_per_s", "dtype", "size"}: the best rate of ``repeats`` ``size`` x ``size``
    matmuls (default 2048 on a CPU, 8192 on a GPU) in fp32 (CPU) or bf16 (GPU)."""
    dtype = torch.bfloat16 if device.type == "cuda" else torch.float32
    n = size or (8192 if device.type == "cuda" else 2048)
    g = torch.Generator().manual_seed(0)
    a = torch.randn(n, n, generator=g).to(device, dtype)
    b = torch.randn(n, n, generator=g).to(device, dtype)
    torch.matmul(a, b)  # warm-up: allocation, kernel choice
    _sync(device)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        torch.matmul(a, b)
        _sync(device)
        best = min(best, time.perf_counter() - t0)
    return {"flops_per_s": 2 * n**3 / best, "dtype": str(dtype).removeprefix("torch."), "size": n}


def roofline(flops: int, seconds: float, peak: dict) -> dict[str, float | int]:
    """The row's roofline figures: counted FLOPs, achieved FLOP/s, and their fraction of the
    measured peak."""
    achieved = flops / seconds
    return {
        "flops": flops,
        "achieved_flops_per_s": achieved,
        "fraction_of_peak": achieved / peak["flops_per_s"],
    }


def describe(row: dict) -> str:
    """`` 12.3 GFLOP  45.6 GFLOP/s  0.31 of peak`` for a row with roofline figures, else ``""``."""
    if "flops" not in row:
        return ""
    return (
        f"  {row['flops'] / 1e9:.2f} GFLOP  {row['achieved_flops_per_s'] / 1e9:.1f} GFLOP/s"
        f"  {row['fraction_of_peak']:.2f} of peak"
    )
