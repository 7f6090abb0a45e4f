"""`planner=cem_lewm` is stable-worldmodel 0.1.1's CEMSolver step for step (same seed, same
candidates, same elites, same returned mean), and the default jepax CEM is not (it clips)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# Run in a subprocess: swm's solver is imported from its files with bare package objects
# (benchmarks/plan_vs_swm.py), which must not leak into the test process's sys.modules.
SCRIPT = r"""
import json, sys
from types import SimpleNamespace
import gymnasium as gym
import torch
sys.path.insert(0, "benchmarks")
from plan_vs_swm import load_swm_cem
from jepax.cli import compose
from jepax.plan.cem import cem_search, clip_actions
from jepax.plan.config import SearchConfig

CEMSolver, _ = load_swm_cem()
B, S, H, A, E, I, SEED = 3, 64, 3, 4, 8, 6, 123
target = 1.6 * torch.randn(B, 1, H, A, generator=torch.Generator().manual_seed(7))
toy = lambda x: ((x - target) ** 2).sum((-1, -2))  # optimum partly outside [-1, 1]
elites = []

class Toy:
    def get_cost(self, info, candidates):
        return toy(candidates)

class Record:
    output_key, history = "elites", []
    def reset(self): pass
    def start_batch(self): pass
    def end_solve(self): pass
    def __call__(self, **kw): elites.append(kw["topk_inds"].sort(dim=1).values)

solver = CEMSolver(Toy(), batch_size=B, num_samples=S, var_scale=1.0, n_steps=I, topk=E,
                   device="cpu", seed=SEED, callbacks=[Record()])
solver.configure(action_space=gym.spaces.Box(-1, 1, (B, A)), n_envs=B,
                 config=SimpleNamespace(horizon=H, action_block=1))
ref = solver.solve({"dummy": torch.zeros(B, 1)})

# the preset, as the CLI composes it
planner = compose("control", ["preset=paper", "planner=cem_lewm"]).planner.search
assert planner.select == "mean" and planner.clip is False, planner
ours_elites = []
def cost(ctx, x):
    J = toy(x)
    ours_elites.append(J.argsort(dim=1)[:, :E].sort(dim=1).values)
    return J
def run(clip, select):
    s = SearchConfig(samples=S, iterations=I, elites=E, init_std=1.0, select=select, clip=clip)
    g = torch.Generator().manual_seed(SEED)
    return cem_search(cost, None, torch.zeros(B, H, A), torch.ones(B, H, A), s, g,
                      decode=lambda x: x, project=clip_actions if clip else None)
chosen, d = run(False, "mean")
same_elites = all(torch.equal(a, b) for a, b in zip(elites, ours_elites[:I], strict=True))
default, _ = run(True, "best")
print(json.dumps({
    "mean_err": float((chosen - ref["actions"]).abs().max()),
    "std_err": float((d["std"] - ref["var"][0]).abs().max()),
    "same_elites": same_elites,
    "outside": float((ref["actions"].abs() > 1).float().mean()),
    "default_err": float((default - ref["actions"]).abs().max()),
}))
"""


@pytest.mark.skipif(
    importlib.util.find_spec("stable_worldmodel") is None, reason="stable-worldmodel not installed"
)
def test_cem_lewm_is_swm_cemsolver_step_for_step():
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["same_elites"], "the elites of some iteration differ from swm's"
    assert r["mean_err"] < 1e-5 and r["std_err"] < 1e-5, r
    assert r["outside"] > 0.1, "the toy optimum should leave [-1, 1] (swm does not clip)"
    assert r["default_err"] > 0.1, "jepax's default CEM should differ (it clips and picks best)"
