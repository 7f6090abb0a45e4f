"""Collection throughput of LeWM's four single-task environments (`jepax collect suite=<env>`).

Usage:
    python benchmarks/collect_lewm_throughput.py                 # every env, 64 and 224 px
    python benchmarks/collect_lewm_throughput.py --envs tworoom --sizes 32 --smoke

Runs real collection (the env's LeWM policy, rendering every 5th step, privileged tokens, HDF5
shards with gzip frames) in one process per measurement, and prints episodes/h, env steps/s,
bytes per episode and, per env, the 224 px / 64 px ratio measured in the same run (the cost of
resolution); one discarded warm-up episode per env first. Writes the numbers as JSON (--out).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from jepax.collect.single_task import _Job, _run_job, episode_seed  # noqa: E402
from jepax.envs.suites import suite_named  # noqa: E402

ENVS = ("pusht", "tworoom", "cube", "reacher")


def measure(env: str, size: int, episodes: int, steps: int) -> dict:
    suite = suite_named(env)
    defaults = suite.collect_defaults
    policy, noise = defaults.policy, defaults.noise
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "shard.h5"
        attrs = {
            "config": f"lewm-{env}",
            "group": "lewm",
            "tier": policy,
            "image_size": size,
            "families": json.dumps([env]),
            "env": env,
        }
        job = _Job(
            suite,
            0,
            list(range(episodes)),
            [episode_seed(0, suite.seed_key, i) for i in range(episodes)],
            str(path),
            steps,
            5,
            size,
            policy,
            noise,
            False,
            attrs,
        )
        t0 = time.perf_counter()
        _, rows, _ = _run_job(job)
        dt = time.perf_counter() - t0
        nbytes = path.stat().st_size
    return {
        "env": env,
        "image_size": size,
        "episodes": episodes,
        "env_steps": (rows - episodes) * 5,
        "seconds": dt,
        "episodes_per_hour": episodes / dt * 3600,
        "env_steps_per_s": (rows - episodes) * 5 / dt,
        "bytes_per_episode": nbytes / episodes,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", nargs="+", default=list(ENVS))
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 224])
    ap.add_argument("--episodes", type=int, default=6, help="episodes per measurement")
    ap.add_argument("--steps", type=int, default=200, help="env steps per episode")
    ap.add_argument("--out", default="collect_lewm_throughput.json")
    ap.add_argument("--smoke", action="store_true", help="tiny run that only checks it works")
    a = ap.parse_args()
    if a.smoke:
        a.envs, a.sizes, a.episodes, a.steps = a.envs[:1], a.sizes[:1], 2, 20
    rows = []
    for env in a.envs:
        measure(env, a.sizes[0], 1, 10)  # warm-up: imports, model compilation, first render
        base = None
        for size in a.sizes:
            r = measure(env, size, a.episodes, a.steps)
            base = base or r["episodes_per_hour"]
            r["ratio_vs_first_size"] = r["episodes_per_hour"] / base
            rows.append(r)
            print(
                f"{env:8s} {size:4d} px: {r['episodes_per_hour']:9.0f} ep/h "
                f"{r['env_steps_per_s']:7.0f} steps/s  {r['bytes_per_episode'] / 1e3:7.1f} kB/ep "
                f"x{r['ratio_vs_first_size']:.2f} vs {a.sizes[0]} px",
                flush=True,
            )
    Path(a.out).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
