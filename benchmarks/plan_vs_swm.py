"""Plan latency: jepax's CEM vs stable-worldmodel 0.1.1's ``CEMSolver`` on the same model, and
z-CEM vs CEM, measured side by side in one run.

Usage:
    python benchmarks/plan_vs_swm.py                       # tiny model, paper budget (300 x 30)
    python benchmarks/plan_vs_swm.py --model paper --plans 3
    python benchmarks/plan_vs_swm.py --smoke               # smoke model and budget: seconds

Rows (one scenario, B = 1, at equal settings: samples x iterations, elites, horizon 5 macro-steps,
action block 5, initial std 1):

    jepax_cem   ``jepax.plan.CEMPlanner`` (``build_planner(name="cem")``).
    jepax_zcem  ``jepax.plan.ZCEMPlanner`` with an untrained paper-sized ``ActionVAE`` prior.
    swm_cem     ``stable_worldmodel.solver.CEMSolver`` (batch_size=1: LeWM's ``get_cost`` only
                works with 1: it reshapes the goal for a single scenario) driving ``SwmCost``,
                which puts the same ``VisualWorldModel`` and ``TerminalLatentCost`` behind
                swm's ``Costable`` interface. Skipped, with a line saying so, when
                stable-worldmodel is absent (the ``bench`` extra; see pyproject.toml for a CPU
                torch).

Every row encodes the history and goal once per plan and then scores ``samples`` candidates per
iteration with one batched rollout, so the rows differ only in the search loop around the model.
Two differences that cost next to nothing: jepax clips candidates to [-1, 1] before scoring (the
adapter clips for swm too, so the model sees the same inputs) and keeps the best candidate seen;
swm returns its final mean. The world model has random weights (latency does not depend on them)
and is in eval mode.

swm's solver modules are loaded without running the ``stable_worldmodel`` package ``__init__``:
that imports its environments and ``torchvision`` (whose PyPI wheels need a CUDA torch), none of
which the solver uses. The solver code that runs is the installed 0.1.1 code, unchanged.

Plans run round-robin (``--plans`` timed rounds after one untimed warm-up plan per row) so a slow
spell of the shared machine hits every row alike; each row reports its median, the ratio to
jepax_cem, and its roofline figures (`benchmarks/roofline.py`: a plan's counted FLOPs, the FLOP/s
it achieves, and their fraction of a large fp32 matmul's rate on the same threads in the same
run). Writes JSON (``--out``).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import importlib.util
import io
import json
import statistics
import sys
import time
import types
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace

import torch

from jepax.data.batch import ACTION_DIM
from jepax.models.world_model import VisualWorldModel
from jepax.plan.action_vae import ActionVAE
from jepax.plan.cem import clip_actions
from jepax.plan.config import PlannerConfig, SearchConfig
from jepax.plan.cost import TerminalLatentCost
from jepax.plan.factory import build_planner
from jepax.train import compose_config

sys.path.insert(0, str(Path(__file__).resolve().parent))
from roofline import count_flops, describe, measured_peak, roofline  # noqa: E402

SWM_VERSION = "0.1.1"


def load_swm_cem() -> tuple[type | None, str]:
    """Import swm's ``CEMSolver`` from its installed files.

    Returns:
        (CEMSolver, version), or (None, why) when stable-worldmodel is not installed.

    Raises:
        RuntimeError: another version than 0.1.1 is installed (its APIs differ).
    """
    spec = importlib.util.find_spec("stable_worldmodel")
    if spec is None:
        return None, "stable-worldmodel is not installed (the [bench] extra, see pyproject.toml)"
    version = importlib.metadata.version("stable-worldmodel")
    if version != SWM_VERSION:
        raise RuntimeError(
            f"this benchmark drives stable-worldmodel {SWM_VERSION}, found {version}"
        )
    if "stable_worldmodel" not in sys.modules:
        # Bare package objects: importing the submodules then skips the package __init__ files
        # (environments, torchvision), which the solver does not need.
        root = Path(spec.origin).parent
        for name, path in (
            ("stable_worldmodel", root),
            ("stable_worldmodel.solver", root / "solver"),
        ):
            pkg = types.ModuleType(name)
            pkg.__path__ = [str(path)]
            sys.modules[name] = pkg
    from stable_worldmodel.solver.cem import CEMSolver

    return CEMSolver, version


class SwmCost:
    """jepax's planning cost behind swm's ``Costable`` interface.

    swm's ``CEMSolver.solve`` expands every tensor of its ``info_dict`` to (B, S, ...) and passes
    the same dict to each iteration's ``get_cost``, so the context is encoded on the first call
    and cached in the dict (as LeWM's ``get_cost`` caches ``goal_emb``).

    Expected ``info_dict`` keys (before the solver's expansion): ``pixels`` uint8
    (B, H0, S_px, S_px, 3), ``goal`` uint8 (B, S_px, S_px, 3), ``action`` (B, H0 - 1, A).

    Args:
        cost: the jepax cost over the deployed world model.
    """

    def __init__(self, cost: TerminalLatentCost) -> None:
        self.cost = cost
        self.calls = 0
        self.evaluations = 0

    def get_cost(self, info_dict: dict, action_candidates: torch.Tensor) -> torch.Tensor:
        """(B, S, T, A) candidates -> (B, S) costs."""
        if "jepax_ctx" not in info_dict:
            info_dict["jepax_ctx"] = self.cost.context(
                info_dict["pixels"][:, 0], info_dict["goal"][:, 0], info_dict["action"][:, 0]
            )
        self.calls += 1
        self.evaluations += action_candidates.shape[1]
        return self.cost(info_dict["jepax_ctx"], clip_actions(action_candidates))

    def criterion(self, info_dict: dict, action_candidates: torch.Tensor) -> torch.Tensor:
        return self.get_cost(info_dict, action_candidates)


def search_config(name: str) -> SearchConfig:
    """The ``conf/search/<name>.yaml`` budget (smoke | tiny | paper)."""
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from jepax.plan.config import register_configs

    register_configs()
    with initialize_config_module("jepax.conf", version_base=None):
        cfg = compose(overrides=["+planner=cem", f"+search={name}"])
    merged = OmegaConf.merge(OmegaConf.structured(PlannerConfig), cfg.planner)
    return OmegaConf.to_object(merged).search


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="tiny", help="model preset: smoke | tiny | paper")
    ap.add_argument("--search", default="paper", help="search preset: smoke | tiny | paper")
    ap.add_argument("--plans", type=int, default=3, help="timed plans per row")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default="plan_vs_swm.json")
    ap.add_argument("--smoke", action="store_true", help="smoke model and budget, 1 plan")
    a = ap.parse_args()
    if a.smoke:
        a.model, a.search, a.plans = "smoke", "smoke", 1
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    mcfg = compose_config(a.model).model
    model = VisualWorldModel(mcfg).eval()
    S_px, H = mcfg.vision.image_size, mcfg.history
    g = torch.Generator().manual_seed(0)
    obs = torch.randint(0, 256, (1, H, S_px, S_px, 3), generator=g, dtype=torch.uint8)
    goal = torch.randint(0, 256, (1, S_px, S_px, 3), generator=g, dtype=torch.uint8)
    a_hist = torch.rand(1, H - 1, mcfg.action_dim, generator=g) * 2 - 1
    search = search_config(a.search)
    cfg = PlannerConfig(name="cem", search=search)

    rows: dict[str, Callable[[], object]] = {}
    cem = build_planner(cfg, model)
    rows["jepax_cem"] = lambda: cem.plan(obs, goal, a_hist)
    zcem = build_planner(PlannerConfig(name="zcem", search=search), model, ActionVAE().eval())
    rows["jepax_zcem"] = lambda: zcem.plan(obs, goal, a_hist)
    CEMSolver, swm_version = load_swm_cem()
    swm_cost = None
    if CEMSolver is not None:
        from gymnasium.spaces import Box

        from jepax.eval.control.swm_harness import swm_cem_solver

        swm_cost = SwmCost(TerminalLatentCost(model, bf16=cfg.bf16))
        solver = swm_cem_solver(CEMSolver, swm_cost, search, "cpu", seed=cfg.seed)
        solver.configure(
            action_space=Box(-1.0, 1.0, shape=(1, ACTION_DIM)),
            n_envs=1,
            config=SimpleNamespace(horizon=cfg.horizon, action_block=cfg.action_block),
        )
        info = {"pixels": obs, "goal": goal, "action": a_hist}

        def swm_plan() -> None:
            with contextlib.redirect_stdout(io.StringIO()):  # solve() prints its own timing
                out = solver.solve(dict(info))
            assert out["actions"].shape == (1, cfg.horizon, cfg.action_block * ACTION_DIM)

        rows["swm_cem"] = swm_plan

    for fn in rows.values():  # untimed warm-up plan per row
        fn()
    if swm_cost is not None:
        assert swm_cost.evaluations == search.samples * search.iterations, (
            f"swm's solver scored {swm_cost.evaluations} candidates, expected "
            f"{search.samples} x {search.iterations}"
        )
    flops = {name: count_flops(fn) for name, fn in rows.items()}  # one more plan each
    peak = measured_peak(torch.device("cpu"))  # the matmul rate on the same threads, now
    times: dict[str, list[float]] = {k: [] for k in rows}
    for _ in range(a.plans):
        for name, fn in rows.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)

    base = statistics.median(times["jepax_cem"])
    res: dict = {
        "model": a.model,
        "search": a.search,
        "samples": search.samples,
        "iterations": search.iterations,
        "elites": search.elites,
        "horizon": cfg.horizon,
        "action_block": cfg.action_block,
        "threads": a.threads,
        "plans": a.plans,
        "swm_version": swm_version if CEMSolver is not None else None,
        "peak": peak,
        "rows": {},
    }
    for name, ts in times.items():
        med = statistics.median(ts)
        res["rows"][name] = {
            "median_s": med,
            "ratio_vs_jepax_cem": med / base,
            "times_s": ts,
            **roofline(flops[name], med, peak),
        }
    if CEMSolver is None:
        res["rows"]["swm_cem"] = {"skipped": swm_version}
    print(
        f"model={a.model} search={a.search} ({search.samples} samples x {search.iterations} "
        f"iterations, top {search.elites}) horizon={cfg.horizon} block={cfg.action_block} "
        f"threads={a.threads} plans={a.plans} peak {peak['flops_per_s'] / 1e9:.1f} GFLOP/s "
        f"({peak['dtype']} matmul {peak['size']}^2)"
    )
    for name, r in res["rows"].items():
        if "skipped" in r:
            print(f"  {name:10s} skipped: {r['skipped']}")
        else:
            print(
                f"  {name:10s} {1e3 * r['median_s']:9.1f} ms/plan  "
                f"x{r['ratio_vs_jepax_cem']:.2f} vs jepax_cem{describe(r)}"
            )
    Path(a.out).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
