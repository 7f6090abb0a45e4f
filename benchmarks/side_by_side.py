"""Two training runs side by side at one thread each vs one after the other at all threads.

Usage:
    python benchmarks/side_by_side.py --preset tiny --arms visual jepax --steps 8

What `jobs=2` of `jepax demo` / `jepax sweep` relies on (``jepax.stages.Stages.parallel``): on a
small CPU one training process does not keep every core busy at the tiny preset, so two
processes at ``threads // 2`` each finish two runs sooner. Measures, in one invocation on the
same synthetic batches (``bench_train_step.step_time``, the median step):

    sequential  = t(arm 1 at T threads) + t(arm 2 at T threads)     one step of each, in turn
    side by side: both arms at T // 2 threads in two processes started together; the time for
                  one step of each is the slower arm's step

and prints the speed-up sequential / side-by-side (> 1: side by side is faster). Writes the
numbers as JSON (``--out``, default ``side_by_side.json``).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
from pathlib import Path

import torch
from torch.utils.data import default_collate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_train_step import step_time  # noqa: E402

from jepax.testing import SyntheticWindows  # noqa: E402
from jepax.train import compose_config  # noqa: E402


def _time_arm(preset: str, arm: str, steps: int, threads: int, start, results) -> None:
    torch.set_num_threads(threads)
    cfg = compose_config(preset, [])
    B, S, H = cfg.train.batch_size, cfg.model.vision.image_size, cfg.model.history
    ds = SyntheticWindows(num_windows=B, image_size=S, history=H, seed=0)
    batch = default_collate([ds[i] for i in range(B)])
    if start is not None:
        start.wait()  # both processes time their steps over the same interval
    results[arm] = step_time(cfg, arm, batch, steps, 2, "cpu")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="tiny")
    p.add_argument("--arms", nargs=2, default=["visual", "jepax"])
    p.add_argument("--steps", type=int, default=8)
    p.add_argument("--threads", type=int, default=torch.get_num_threads())
    p.add_argument("--out", default="side_by_side.json")
    args = p.parse_args()
    ctx = multiprocessing.get_context("spawn")
    with ctx.Manager() as m:
        seq = m.dict()
        for arm in args.arms:  # one after the other, each at all threads
            proc = ctx.Process(
                target=_time_arm, args=(args.preset, arm, args.steps, args.threads, None, seq)
            )
            proc.start()
            proc.join()
        par, start = m.dict(), ctx.Barrier(2)
        half = max(1, args.threads // 2)
        procs = [
            ctx.Process(target=_time_arm, args=(args.preset, a, args.steps, half, start, par))
            for a in args.arms
        ]
        for proc in procs:
            proc.start()
        for proc in procs:
            proc.join()
        seq, par = dict(seq), dict(par)
    sequential = sum(seq.values())
    side = max(par.values())
    print(f"preset={args.preset} threads={args.threads} (side by side: {half} each)")
    for arm in args.arms:
        print(
            f"  {arm:8s} alone {1e3 * seq[arm]:7.1f} ms/step   side by side {1e3 * par[arm]:7.1f}"
        )
    print(
        f"  one step of each: {sequential:.3f} s in turn, {side:.3f} s side by side "
        f"-> speed-up x{sequential / side:.2f}"
    )
    with open(args.out, "w") as f:
        json.dump(
            {
                "preset": args.preset,
                "threads": args.threads,
                "sequential": seq,
                "side_by_side": par,
                "speedup": sequential / side,
            },
            f,
            indent=2,
        )


if __name__ == "__main__":
    main()
