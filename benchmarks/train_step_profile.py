"""Where a training step's time goes, by kind of operator, and what the attention kernel costs.

Usage:
    python benchmarks/train_step_profile.py --preset tiny --corpus runs/demo-tworoom/corpus
    python benchmarks/train_step_profile.py --smoke          # makes a smoke corpus in a temp dir

For each arm (``--arms``), the full optimizer step of ``benchmarks/train_throughput.py`` (as
``jepax train`` runs it) on one batch of real windows kept in memory, under ``torch.profiler``:
the self time of its operators grouped into

    matmul      aten::mm, addmm, bmm, linear (the GEMMs of ViT, predictor, projector)
    attention   scaled_dot_product_attention kernels, forward and backward
    conv        the patch embedding
    sigreg      sin / cos of SIGReg's characteristic function
    norm        layer norm, forward and backward
    activation  gelu, silu, their backward
    optimizer   AdamW's step
    other       everything else (elementwise, copies, reductions)

as fractions of the step. Then the median step time with SDPA restricted to its ``math``
kernel over the default choice (the same run, alternating): whether another attention kernel
would make the step faster on this machine. Read the fractions and the ratio, not the
absolute numbers (the machine is shared). Writes JSON (``--out``) after every arm, with
``complete`` false until the last.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch.nn.attention import SDPBackend, sdpa_kernel
from torch.profiler import ProfilerActivity, profile

sys.path.insert(0, str(Path(__file__).parent))
from train_throughput import Stepper, memory_batch, smoke_corpus, sync  # noqa: E402

DEVICE = torch.device("cuda" if torch.cuda.is_available() else "cpu")

GROUPS = {
    "matmul": ("aten::mm", "aten::addmm", "aten::bmm", "aten::linear", "aten::matmul"),
    "attention": ("scaled_dot_product", "flash_attention", "_efficient_attention"),
    "conv": ("convolution",),
    "sigreg": ("aten::sin", "aten::cos"),
    "norm": ("layer_norm",),
    "activation": ("gelu", "silu"),
    "optimizer": ("Optimizer.step", "_fused_adamw", "_foreach_"),
}


def group_of(op: str) -> str:
    for group, keys in GROUPS.items():
        if any(k in op for k in keys):
            return group
    return "other"


def breakdown(step, batch, steps: int) -> dict[str, float]:
    """Fractions of the profiled self time per operator group over ``steps`` steps."""
    with _no_stderr(), profile(activities=[ProfilerActivity.CPU, *_cuda()]) as prof:
        for _ in range(steps):
            step(batch)
        sync(DEVICE)
    totals: dict[str, float] = {}
    for ev in prof.key_averages():
        if ev.key.startswith("autograd::") or ev.key.startswith("ProfilerStep"):
            continue  # wrappers: their operators are counted themselves
        t = ev.self_device_time_total if _cuda() else ev.self_cpu_time_total
        totals[group_of(ev.key)] = totals.get(group_of(ev.key), 0.0) + t
    whole = sum(totals.values()) or 1.0
    return {g: totals.get(g, 0.0) / whole for g in [*GROUPS, "other"]}


def attention_ratio(step, batch, steps: int) -> dict[str, float]:
    """Median s/step with the default SDPA kernel choice and with ``math`` only, alternated
    so that drifts of a shared machine hit both."""
    times: dict[str, list[float]] = {"default": [], "math": []}
    choices = {"default": None, "math": [SDPBackend.MATH]}
    for _ in range(2):  # warm both
        for backends in choices.values():
            with sdpa_kernel(backends) if backends else contextlib.nullcontext():
                step(batch)
    for _, (kind, backends) in itertools.product(range(steps), choices.items()):
        with sdpa_kernel(backends) if backends else contextlib.nullcontext():
            t0 = time.perf_counter()
            step(batch)
            sync(DEVICE)
            times[kind].append(time.perf_counter() - t0)
    out = {f"{k}_s_per_step": statistics.median(v) for k, v in times.items()}
    out["math_over_default"] = out["math_s_per_step"] / out["default_s_per_step"]
    return out


@contextlib.contextmanager
def _no_stderr():
    """File descriptor 2 to /dev/null: the profiler's C++ side prints a line at each start and
    stop there."""
    sys.stderr.flush()
    saved = os.dup(2)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)


def _cuda() -> list:
    return [ProfilerActivity.CUDA] if DEVICE.type == "cuda" else []


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="tiny")
    p.add_argument("--corpus", default=None, help="corpus at the preset's image size")
    p.add_argument("--arms", nargs="*", default=["visual", "jepax"])
    p.add_argument("--batch", type=int, default=None, help="override the preset's batch")
    p.add_argument("--steps", type=int, default=8)
    p.add_argument("--threads", type=int, default=torch.get_num_threads())
    p.add_argument("--out", default="train_step_profile.json")
    p.add_argument("--smoke", action="store_true", help="smoke preset and corpus, 2 steps")
    args = p.parse_args()
    tmp = tempfile.TemporaryDirectory()
    if args.smoke:
        args.preset, args.steps = "smoke", 2
        args.corpus = args.corpus or str(smoke_corpus(Path(tmp.name)))
    if args.corpus is None:
        sys.exit("--corpus is required (a corpus at the preset's image size), or --smoke")
    torch.set_num_threads(args.threads)
    device = DEVICE
    cfg, _, batch = memory_batch(args.preset, args.batch, args.corpus, device)
    B = cfg.train.batch_size
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    print(
        f"preset={args.preset} batch={B} image={cfg.model.vision.image_size}px device={name} "
        f"threads={args.threads}"
    )
    meta = {"preset": args.preset, "batch": B, "device": name, "threads": args.threads}
    rows = {}

    def save(complete: bool) -> None:  # after every arm: a time limit keeps the arms measured
        doc = {**meta, "torch": torch.__version__, "complete": complete, "rows": rows}
        tmp = Path(args.out + ".tmp")
        tmp.write_text(json.dumps(doc, indent=2))
        tmp.replace(args.out)

    for arm in args.arms:
        step = Stepper(cfg, arm, device, compile_=False)
        for _ in range(2):
            step(batch)  # warm-up
        rows[arm] = {"fractions": breakdown(step, batch, args.steps)}
        rows[arm].update(attention_ratio(step, batch, args.steps))
        f = rows[arm]["fractions"]
        print(
            f"  {arm:8s} "
            + "  ".join(f"{g} {100 * v:.0f}%" for g, v in f.items())
            + f"  | math-only attention / default: {rows[arm]['math_over_default']:.2f}"
        )
        save(False)
    save(True)
    tmp.cleanup()


if __name__ == "__main__":
    main()
