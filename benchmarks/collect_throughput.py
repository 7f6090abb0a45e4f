"""Collection throughput: episodes/h at 64 and 224 px with 1 and 2 processes.

Usage:
    python benchmarks/collect_throughput.py                     # 64 and 224 px, 1 and 2 procs
    python benchmarks/collect_throughput.py --episodes 4 --sizes 32 --smoke

Runs real `jepax collect` jobs (clean experts, rendering, HDF5 shards with gzip frames) over a
fixed mix of configurations (one per implemented group) into a temporary directory, and prints
episodes/h, bytes per episode, and the 2-process / 1-process ratio measured in the same run.
Writes the numbers as JSON (--out).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from jepax.collect.tabletop import Job, _run_jobs

CONFIGS = ("push-block", "pick-place-block", "stack-block-on-book")


def measure(size: int, workers: int, episodes: int) -> dict:
    with tempfile.TemporaryDirectory() as d:
        shard_dir = Path(d)
        per_job = max(1, episodes // (len(CONFIGS) * 2))
        jobs = [
            Job(c, "clean", part, part * per_job, per_job, 0.0, 0, size, "front")
            for c in CONFIGS
            for part in range(2)
        ]
        t0 = time.perf_counter()
        _run_jobs(jobs, shard_dir, workers, log=lambda s: None)
        dt = time.perf_counter() - t0
        n = sum(j.count for j in jobs)
        size_bytes = sum(p.stat().st_size for p in shard_dir.glob("*.h5"))
    return {
        "image_size": size,
        "workers": workers,
        "episodes": n,
        "seconds": dt,
        "episodes_per_hour": 3600 * n / dt,
        "bytes_per_episode": size_bytes / n,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 224])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--episodes", type=int, default=24, help="episodes per measurement")
    ap.add_argument("--out", default="collect_throughput.json")
    ap.add_argument("--smoke", action="store_true", help="tiny run that only checks it works")
    a = ap.parse_args()
    if a.smoke:
        a.sizes, a.workers, a.episodes = [32], [1], 6
    rows = []
    for size in a.sizes:
        base = None
        for w in a.workers:
            r = measure(size, w, a.episodes)
            base = base or r["episodes_per_hour"]
            r["ratio_vs_1_process"] = r["episodes_per_hour"] / base
            rows.append(r)
            print(
                f"{size:4d} px  {w} proc  {r['episodes_per_hour']:8.0f} episodes/h  "
                f"{r['bytes_per_episode'] / 1e3:8.1f} kB/episode  "
                f"x{r['ratio_vs_1_process']:.2f} vs 1 process"
            )
    Path(a.out).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
