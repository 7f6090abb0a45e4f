"""Batched vs one-by-one planning: scenario plans per second, and how far the plans differ.

    python benchmarks/control_batch.py --model tiny --search tiny --batch 8
    python benchmarks/control_batch.py --model paper --search paper --batch 32 --device cuda
    python benchmarks/control_batch.py --smoke     # smoke model and budget, batch 2

`jepax control batch=B` plans B scenarios in one CEM solve (B x samples candidates through the
world model per iteration); the simulators step separately either way, so the planning time is
what batching changes. Both modes plan the same B scenarios (random frames, random-weight
``VisualWorldModel`` in eval mode: timing does not depend on the weights) with the same
per-scenario seeds, after one untimed warm-up of each. Reported: plans/s of each mode, their
ratio (batched / sequential), and the agreement of the plans: the largest difference of the
chosen actions and of their costs (exactly 0 for a batch-invariant cost; a world model's
batched matrix products round differently in the last bits, which can change a near-tie
between elites).
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from jepax.models.world_model import VisualWorldModel
from jepax.plan.config import PlannerConfig
from jepax.plan.factory import build_planner
from jepax.train import compose_config

try:
    from plan_latency import search_preset
except ImportError:  # run from another directory
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from plan_latency import search_preset


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="tiny", help="model preset: smoke | tiny | paper")
    ap.add_argument("--search", default="tiny", help="search preset: smoke | tiny | paper")
    ap.add_argument("--batch", type=int, default=8, help="scenarios per batched plan")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    ap.add_argument("--smoke", action="store_true", help="smoke model and budget, batch 2")
    args = ap.parse_args()
    if args.smoke:
        args.model, args.search, args.batch = "smoke", "smoke", 2
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    mcfg = compose_config(args.model).model
    model = VisualWorldModel(mcfg).eval().to(args.device)
    B, S_px, H = args.batch, mcfg.vision.image_size, mcfg.history
    g = torch.Generator().manual_seed(0)
    obs = torch.randint(0, 256, (B, H, S_px, S_px, 3), generator=g, dtype=torch.uint8)
    goal = torch.randint(0, 256, (B, S_px, S_px, 3), generator=g, dtype=torch.uint8)
    a_hist = torch.rand(B, H - 1, mcfg.action_dim, generator=g) * 2 - 1
    obs, goal, a_hist = obs.to(args.device), goal.to(args.device), a_hist.to(args.device)
    cfg = PlannerConfig(name="cem", search=search_preset(args.search).search)
    planner = build_planner(cfg, model)
    seeds = list(range(B))

    def sequential():
        out = []
        for b in seeds:
            planner.reset(seed=b)
            out.append(planner.plan(obs[b : b + 1], goal[b : b + 1], a_hist[b : b + 1]))
        return torch.cat([r.actions for r in out]), torch.cat([r.cost for r in out])

    def batched():
        planner.reset(seed=seeds)
        r = planner.plan(obs, goal, a_hist)
        return r.actions, r.cost

    times = {}
    results = {}
    for name, fn in (("sequential", sequential), ("batched", batched)):
        fn()  # warm-up
        _sync(args.device)
        t0 = time.perf_counter()
        results[name] = fn()
        _sync(args.device)
        times[name] = time.perf_counter() - t0
    (a_seq, c_seq), (a_bat, c_bat) = results["sequential"], results["batched"]
    row = {
        "model": args.model,
        "search": args.search,
        "samples": cfg.search.samples,
        "iterations": cfg.search.iterations,
        "batch": B,
        "device": args.device,
        "threads": args.threads,
        "plans_per_s": {k: round(B / t, 3) for k, t in times.items()},
        "ratio_batched_vs_sequential": round(times["sequential"] / times["batched"], 3),
        "max_action_diff": float((a_seq - a_bat).abs().max()),
        "max_cost_diff": float((c_seq - c_bat).abs().max()),
        "same_plan": int((a_seq - a_bat).abs().amax((1, 2)).le(1e-4).sum()),
    }
    print(json.dumps(row))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(row, f, indent=2)


if __name__ == "__main__":
    main()
