"""Training-step time per arm (forward + backward + clip + AdamW) on synthetic windows.

Usage:
    python benchmarks/bench_train_step.py --preset tiny --steps 10 --threads 2
    python benchmarks/bench_train_step.py --preset tiny --arms visual jepax
    python benchmarks/bench_train_step.py --smoke    # smoke preset, 1 step: checks it runs
    python benchmarks/bench_train_step.py --batch 64 --set model.vision.image_size=112 \
        --set model.vision.patch_size=14            # another frame / patch size

Prints ms/step per arm and the ratio to the visual arm, and writes the numbers as JSON
(``--out``, default ``bench_train_step.json``). The data are ``jepax.testing.SyntheticWindows`` at
the preset's image size and batch size: the step time does not depend on what the pixels show.
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from torch.utils.data import default_collate

from jepax.objectives import ARMS, TrainingSystem, combine, compute_terms, loss_weights
from jepax.testing import SyntheticWindows
from jepax.train import compose_config


def step_time(cfg, arm: str, batch: dict, steps: int, warmup: int, device: str) -> float:
    from omegaconf import OmegaConf

    loss_cfg = OmegaConf.to_object(cfg.train.loss)
    torch.manual_seed(0)
    system = TrainingSystem(cfg.model, loss_cfg, arm).train().to(device)
    batch = {k: v.to(device) for k, v in batch.items()}
    # bf16 autocast on GPUs, as train.precision="auto" does.
    bf16 = device.startswith("cuda") and torch.cuda.is_bf16_supported()
    weights = loss_weights(arm, loss_cfg)
    o = cfg.train.optim
    opt = torch.optim.AdamW(system.parameters(), lr=o.lr, weight_decay=o.weight_decay)
    times = []
    for i in range(warmup + steps):
        t0 = time.perf_counter()
        with torch.autocast(device_type=device.split(":")[0], dtype=torch.bfloat16, enabled=bf16):
            loss = combine(compute_terms(system, batch), weights)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(system.parameters(), cfg.train.grad_clip)
        opt.step()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    times.sort()
    return times[len(times) // 2]  # median: robust to other jobs on a shared machine


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="tiny")
    p.add_argument("--arms", nargs="*", default=list(ARMS))
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--threads", type=int, default=torch.get_num_threads())
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--out", default="bench_train_step.json")
    p.add_argument("--smoke", action="store_true", help="smoke preset, 1 step, no warm-up")
    p.add_argument(
        "--batch", type=int, default=None, help="override the preset's batch (paper on a CPU)"
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config override (repeatable), e.g. model.vision.image_size=112",
    )
    args = p.parse_args()
    if args.smoke:
        args.preset, args.steps, args.warmup = "smoke", 1, 0
    torch.set_num_threads(args.threads)
    overrides = [f"train.batch_size={args.batch}"] if args.batch else []
    cfg = compose_config(args.preset, overrides + args.set)
    B, S, H = cfg.train.batch_size, cfg.model.vision.image_size, cfg.model.history
    ds = SyntheticWindows(num_windows=B, image_size=S, history=H, seed=0)
    batch = default_collate([ds[i] for i in range(B)])
    res = {a: step_time(cfg, a, batch, args.steps, args.warmup, args.device) for a in args.arms}
    base = res.get("visual")
    print(
        f"preset={args.preset} batch={B} image={S}px patch={cfg.model.vision.patch_size}px "
        f"H={H} device={args.device} threads={args.threads}"
    )
    for arm, t in res.items():
        ratio = f"{t / base:5.2f}x visual" if base else ""
        print(f"  {arm:11s} {1e3 * t:8.1f} ms/step  {ratio}")
    with open(args.out, "w") as f:
        meta = {"preset": args.preset, "batch": B, "device": args.device, "threads": args.threads}
        meta["overrides"] = list(args.set)
        json.dump({**meta, "seconds_per_step": res}, f, indent=2)


if __name__ == "__main__":
    main()
