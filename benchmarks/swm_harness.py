"""Does jepax's LeWM-protocol control score a model as stable-worldmodel's own harness does?

    python benchmarks/swm_harness.py --run runs/tworoom/jepax --data data/tworoom --n 50

Runs `jepax control planner=cem_lewm history=1 batch=1` twice on the same run, corpus and
scenario draw: once with jepax's MPC loop (``harness=jepax``) and once inside stable-worldmodel
0.1.1's `World.evaluate` + `WorldModelPolicy` + `CEMSolver` on the exported model
(``harness=swm``; `jepax.eval.control.swm_harness` says what is and is not the same). Prints
and writes (``--out``, JSON) both success rates with 95 % intervals, the per-scenario outcome
agreement (and the discordant pairs, McNemar's exact p), the scenarios whose whole trajectory
agrees (same first-success step; for failures, the same final state to 1e-9), and where the
rest differ. Extra ``key=value`` arguments go to both `jepax control` runs.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np


def compare(a: list[dict], b: list[dict]) -> dict:
    """Agreement of two control.json scenario lists (harness=jepax `a`, harness=swm `b`)."""
    from jepax.stats import mcnemar_exact, wilson_interval

    keys = ("id", "episode", "start_row", "goal_row", "budget_rows")
    if [[s[k] for k in keys] for s in a] != [[s[k] for k in keys] for s in b]:
        raise SystemExit("the two runs drew different scenarios")
    same_outcome = [x["success"] == y["success"] for x, y in zip(a, b, strict=True)]
    same_path = []
    for x, y in zip(a, b, strict=True):
        if x["success"] != y["success"]:
            same_path.append(False)
        elif x["success"]:  # swm stops at the success, jepax runs on: compare when it came
            same_path.append(x["success_step"] == y["success_step"])
        else:
            same_path.append(
                bool(np.allclose(x["final_state"], y["final_state"], rtol=0, atol=1e-9))
            )
    n = len(a)
    sa, sb = sum(s["success"] for s in a), sum(s["success"] for s in b)
    test = mcnemar_exact(np.array([s["success"] for s in a]), np.array([s["success"] for s in b]))
    return {
        "n": n,
        "success": {
            "jepax": {"k": sa, "rate": sa / n, "ci95": wilson_interval(sa, n)},
            "swm": {"k": sb, "rate": sb / n, "ci95": wilson_interval(sb, n)},
        },
        "same_outcome": sum(same_outcome),
        "same_trajectory": sum(same_path),
        "discordant": {"jepax_only": test.a_only, "swm_only": test.b_only},
        "mcnemar_p": test.p_value,
        "differing_ids": [s["id"] for s, ok in zip(a, same_path, strict=True) if not ok],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="a trained jepax run directory")
    ap.add_argument("--data", required=True, help="its corpus (Push-T, Two-Room, Cube or Reacher)")
    ap.add_argument("--n", type=int, default=50, help="scenarios")
    ap.add_argument("--out", default="swm_harness")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("overrides", nargs="*", help="more key=value for both control runs")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    import torch

    torch.set_num_threads(args.threads)
    from jepax.cli import main as jepax

    out = Path(args.out)
    common = [
        f"run={args.run}",
        f"data={args.data}",
        "planner=cem_lewm",
        "history=1",
        "batch=1",
        f"scenarios.n={args.n}",
        *args.overrides,
    ]
    records, walls = {}, {}
    for harness in ("jepax", "swm"):
        t0 = time.time()
        jepax(["control", *common, f"harness={harness}", f"out={out / harness}"])
        walls[harness] = time.time() - t0
        records[harness] = json.loads((out / harness / "control.json").read_text())
    result = compare(records["jepax"]["scenarios"], records["swm"]["scenarios"])
    result.update(
        command=" ".join(["python", *sys.argv]),
        wall_s=walls,
        planner_settings=records["jepax"]["protocol"]["planner_settings"],
    )
    (out / "agreement.json").write_text(json.dumps(result, indent=2))
    s = result["success"]
    print(
        f"success: jepax {s['jepax']['k']}/{result['n']} ({s['jepax']['rate']:.0%}), "
        f"swm {s['swm']['k']}/{result['n']} ({s['swm']['rate']:.0%}); same outcome "
        f"{result['same_outcome']}/{result['n']}, same trajectory "
        f"{result['same_trajectory']}/{result['n']}; discordant "
        f"{result['discordant']['jepax_only']} : {result['discordant']['swm_only']} "
        f"(McNemar p {result['mcnemar_p']:.2f}); written to {out / 'agreement.json'}"
    )


if __name__ == "__main__":
    main()
