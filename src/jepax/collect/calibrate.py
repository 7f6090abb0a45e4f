"""Per-family calibration of the noise factor k (paper Appendix G).

For each interaction group and noise tier, k is found by bisection (in log space) so that the
noisy expert's failure rate on that group lands in the tier's target band. Every evaluation of
k uses the same episode seeds (common random numbers), so the failure rate changes only through
k. Results, including every evaluated (k, failure rate) pair, are saved as JSON and reused.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from jepax.data.corpus import write_json_atomic
from jepax.data.noise import NoiseLevel

TIERS: dict[str, tuple[float, float] | None] = {
    "clean": None,
    "band": (0.20, 0.30),
    "s50": (0.45, 0.55),
    "s20": (0.75, 0.85),
    "s0": (0.98, 1.00),
}
"""Noise tiers and their target failure-rate bands (None: noise disabled)."""


@dataclass
class Calibration:
    """Result for one (group, tier)."""

    group: str
    tier: str
    k: float
    failure_rate: float
    in_band: bool
    episodes: int
    trace: list[tuple[float, float]] = field(default_factory=list)


def failure_rate(configs: list[str], k: float, episodes: int, seed: int) -> float:
    """Failure rate of the noisy expert at factor k over `episodes` round-robin episodes."""
    from jepax.envs.tabletop.env import TabletopEnv
    from jepax.envs.tabletop.rollout import run_episode
    from jepax.envs.tabletop.tasks import get_config

    level = NoiseLevel.from_k(k)
    envs = {}
    fails = 0
    for i in range(episodes):
        name = configs[i % len(configs)]
        cfg = get_config(name)
        if name not in envs:
            envs[name] = TabletopEnv(cfg.asset_names)
        rng = np.random.default_rng([seed, i])
        scenario = cfg.sample(rng)
        ep = run_episode(cfg, envs[name], scenario, level, rng, render=False)
        fails += not ep.success
    for env in envs.values():
        env.close()
    return fails / episodes


def calibrate_group(
    group: str,
    configs: list[str],
    tier: str,
    episodes: int,
    max_iters: int,
    seed: int,
    k_range: tuple[float, float],
) -> Calibration:
    """Bisection on log k until the failure rate is inside the tier's band (or iters run out)."""
    band = TIERS[tier]
    if band is None:
        return Calibration(group, tier, 0.0, float("nan"), True, 0)
    lo, hi = band
    k_lo, k_hi = k_range
    trace: list[tuple[float, float]] = []
    best = None
    for _ in range(max_iters):
        k = math.sqrt(k_lo * k_hi)
        f = failure_rate(configs, k, episodes, seed)
        trace.append((k, f))
        dist = 0.0 if lo <= f <= hi else min(abs(f - lo), abs(f - hi))
        if best is None or dist < best[0]:
            best = (dist, k, f)
        if lo <= f <= hi:
            break
        if f < lo:
            k_lo = k
        else:
            k_hi = k
    _, k, f = best
    return Calibration(group, tier, k, f, lo <= f <= hi, episodes, trace)


def _calibrate_star(args) -> Calibration:
    return calibrate_group(*args)


def load_or_calibrate(
    path: Path,
    groups: dict[str, list[str]],
    tiers: list[str],
    episodes: int,
    max_iters: int,
    seed: int,
    k_range: tuple[float, float],
    log=print,
    workers: int = 1,
) -> dict[tuple[str, str], Calibration]:
    """Calibrations for every (group, tier); reuses `path` where it has a matching entry.

    Missing (group, tier) pairs are independent bisections, run on `workers` processes; each
    result is saved as soon as it arrives, so an interrupted calibration resumes.
    """
    path = Path(path)
    saved: dict[str, dict] = json.loads(path.read_text()) if path.exists() else {}
    out: dict[tuple[str, str], Calibration] = {}
    todo = []
    for group, configs in groups.items():
        for tier in tiers:
            entry = saved.get(f"{group}/{tier}")
            if entry is not None and entry["episodes"] >= episodes * (TIERS[tier] is not None):
                entry = {**entry, "trace": [tuple(t) for t in entry["trace"]]}
                out[(group, tier)] = Calibration(**entry)
            else:
                todo.append((group, configs, tier, episodes, max_iters, seed, k_range))
    if not todo:
        return out
    if workers > 1 and len(todo) > 1:
        import multiprocessing as mp

        pool = mp.get_context("spawn").Pool(min(workers, len(todo)))
        results = pool.imap_unordered(_calibrate_star, todo)
    else:
        pool, results = None, map(_calibrate_star, todo)
    try:
        for cal in results:
            key = f"{cal.group}/{cal.tier}"
            log(
                f"calibrated {key}: k={cal.k:.4g} failure={cal.failure_rate:.2f} "
                f"({'in band' if cal.in_band else 'closest found'}, {len(cal.trace)} evaluations)"
            )
            out[(cal.group, cal.tier)] = cal
            saved[key] = asdict(cal)
            write_json_atomic(path, saved)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    return out
