"""Latency of one plan (CEM and z-CEM) with the deployed world model at a size preset.

    python benchmarks/plan_latency.py --model paper --search paper --plans 3
    python benchmarks/plan_latency.py --model tiny --search tiny --threads 1 --device cuda
    python benchmarks/plan_latency.py --smoke    # smoke model and budget, 1 plan
    python benchmarks/plan_latency.py --out plan_latency.jsonl   # also into a file

The world model is ``VisualWorldModel`` with random weights (latency does not depend on them),
in eval mode; the prior is an untrained paper-sized ``ActionVAE``. One plan = encoding the
H = 3 history frames and the goal once, then ``iterations`` batched rollouts of ``samples``
candidates over 5 macro-steps. Prints one JSON line per planner with the median over
``--plans`` timed plans (after one untimed warm-up plan).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from jepax.models.world_model import VisualWorldModel
from jepax.plan.action_vae import ActionVAE
from jepax.plan.config import PlannerConfig
from jepax.plan.factory import build_planner
from jepax.train import compose_config


def search_preset(name: str) -> PlannerConfig:
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from jepax.plan.config import register_configs

    register_configs()
    with initialize_config_module("jepax.conf", version_base=None):
        cfg = compose(overrides=["+planner=cem", f"+search={name}"])
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(PlannerConfig), cfg.planner))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="paper", help="model preset: smoke | tiny | paper")
    ap.add_argument("--search", default="paper", help="search preset: smoke | tiny | paper")
    ap.add_argument("--planners", default="cem,zcem")
    ap.add_argument("--plans", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default=None, help="also write the JSON lines here")
    ap.add_argument("--smoke", action="store_true", help="smoke model and budget, 1 plan")
    args = ap.parse_args()
    if args.smoke:
        args.model, args.search, args.plans = "smoke", "smoke", 1
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    mcfg = compose_config(args.model).model
    model = VisualWorldModel(mcfg).eval().to(args.device)
    prior = ActionVAE().eval().to(args.device)
    S_px, H = mcfg.vision.image_size, mcfg.history
    g = torch.Generator().manual_seed(0)
    obs = torch.randint(0, 256, (1, H, S_px, S_px, 3), generator=g, dtype=torch.uint8)
    goal = torch.randint(0, 256, (1, S_px, S_px, 3), generator=g, dtype=torch.uint8)
    a_hist = torch.rand(1, H - 1, mcfg.action_dim, generator=g) * 2 - 1
    obs, goal, a_hist = obs.to(args.device), goal.to(args.device), a_hist.to(args.device)
    base = search_preset(args.search)
    if args.out:
        open(args.out, "w").close()  # one line per planner, appended as each finishes
    for name in args.planners.split(","):
        cfg = PlannerConfig(name=name, search=base.search)
        planner = build_planner(cfg, model, prior)
        times = []
        for i in range(args.plans + 1):
            if args.device.startswith("cuda"):
                torch.cuda.synchronize()
            t0 = time.perf_counter()
            planner.plan(obs, goal, a_hist)
            if args.device.startswith("cuda"):
                torch.cuda.synchronize()
            if i:  # the first plan warms up allocators and kernels
                times.append(time.perf_counter() - t0)
        s = cfg.search
        line = json.dumps(
            {
                "planner": name,
                "model": args.model,
                "search": args.search,
                "samples": s.samples,
                "iterations": s.iterations,
                "elites": s.elites,
                "horizon": cfg.horizon,
                "device": args.device,
                "threads": args.threads,
                "plans": args.plans,
                "median_s": round(statistics.median(times), 4),
                "times_s": [round(t, 4) for t in times],
            }
        )
        print(line)
        if args.out:
            with open(args.out, "a") as f:
                f.write(line + "\n")


if __name__ == "__main__":
    main()
