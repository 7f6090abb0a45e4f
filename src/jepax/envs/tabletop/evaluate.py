"""Measure the scripted experts: success per configuration and subtask at a noise level.

    jepax experts episodes=50 out=runs/experts          # clean experts, every configuration
    jepax experts configs=[push-book] k=0.5 episodes=20  # a noisy expert at factor k

Writes `<out>/experts.json` with per-configuration success rates, per-subtask rates, mean
episode length in rows, wall time, and the protocol (seeds, k, episodes).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from jepax.data.corpus import write_json_atomic
from jepax.data.noise import NoiseLevel


def evaluate_experts(
    configs: list[str], episodes: int, k: float = 0.0, seed: int = 0, log=print
) -> dict:
    """Run `episodes` seeded episodes of each configuration's expert without rendering."""
    from jepax.envs.tabletop.env import TabletopEnv
    from jepax.envs.tabletop.rollout import run_episode
    from jepax.envs.tabletop.tasks import get_config

    level = NoiseLevel.from_k(k)
    results = {}
    for name in configs:
        cfg = get_config(name)
        env = TabletopEnv(cfg.asset_names)
        t0 = time.time()
        ok, rows, sub = [], [], {s: [] for s in cfg.subtasks}
        for i in range(episodes):
            rng = np.random.default_rng([seed, i])
            ep = run_episode(cfg, env, cfg.sample(rng), level, rng, render=False)
            ok.append(ep.success)
            rows.append(ep.rows)
            for s, v in ep.subtask_success.items():
                sub[s].append(v)
        env.close()
        results[name] = {
            "group": cfg.group,
            "success": float(np.mean(ok)),
            "subtask_success": {s: float(np.mean(v)) for s, v in sub.items()},
            "mean_rows": float(np.mean(rows)),
            "max_rows": int(np.max(rows)),
            "seconds": time.time() - t0,
        }
        log(
            f"{name:26s} success {results[name]['success']:.2f}  "
            f"{results[name]['subtask_success']}  rows {results[name]['mean_rows']:.1f}"
        )
    return {
        "configs": results,
        "protocol": {
            "episodes": episodes,
            "k": k,
            "seed": seed,
            "sigma_p": level.sigma_p,
            "sigma_a": level.sigma_a,
        },
    }


def run(configs: list[str], episodes: int, k: float, seed: int, out: str) -> Path:
    res = evaluate_experts(configs, episodes, k, seed)
    path = Path(out) / "experts.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, res)
    return path
