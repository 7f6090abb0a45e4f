"""LeWM's control protocol run by stable-worldmodel 0.1.1's own evaluation harness.

    jepax control run=runs/tworoom/jepax data=data/tworoom planner=cem_lewm history=1 \\
        harness=swm out=runs/tworoom/jepax/eval-swm

The scenarios are jepax's (`SingleTaskSuite.sample_scenarios`, the same draw as
``harness=jepax``); everything after the draw is swm's code, unchanged:

- the dataset is swm's own reader over the corpus's shards (`swm_dataset`): a jepax shard is an
  HDF5 file with ``ep_len`` / ``ep_offset`` and per-row columns, the layout of swm's
  `HDF5Dataset`, which reads it with ``keys_to_load`` = the env's `swm_keys` (``pixels`` and
  ``sim_state`` for Push-T and Two-Room, ``pixels``, ``qpos`` and ``qvel`` for Cube and
  Reacher, whose env methods take qpos and qvel apart) (a row's
  ``action`` is a chunk of ``frameskip`` env actions, not the env-step action swm's `World`
  keeps in its observation buffer, and the policy does not use it: `LeWM.rollout` replaces it
  with the candidate actions);
- the model is the run exported (`jepax export`, layout swm) and loaded by swm's
  `load_pretrained`; its `LeWM.get_cost` is the planning cost;
- each scenario is `World.evaluate(dataset=, episodes_idx=, start_steps=, goal_offset=,
  eval_budget=, callables=)` with a `WorldModelPolicy` over a `CEMSolver` seeded with the
  scenario's id (jepax seeds each scenario's planner with its id too, `mpc_batch`).

What is the same as ``harness=jepax planner=cem_lewm history=1 batch=1``, and why it can be:
the env is restored to the start state and goal by the env methods jepax's adapter calls
(`SwmHarnessed.swm_callables`, run after swm's own unseeded reset; where the restore depends
on what came before, Push-T's, they first reset with jepax's seed); the first observation and
the goal image are the corpus's frames (swm copies the dataset's start and goal rows into the
observation); later observations are the env's render turned into a frame exactly as at
collection (`SwmHarnessed.swm_render`, in a gymnasium wrapper below swm's `MegaWrapper`, whose
own resize is then the identity; the same wrapper applies `swm_prepare`, e.g. the shadowless
MJCF of Cube and Reacher, and hands the env actions in the adapter's dtype); the solver draws
the same candidates from the same seed (`planner=cem_lewm` is `CEMSolver` step for step,
tests/plan/test_cem_lewm.py) and its actions are executed unclipped on both sides; success is
the env's `terminated` ORed over every step. The env swm restores is in the adapter's state
bit for bit and stays there under the same actions (tests/eval/control/test_swm_harness.py,
all four envs).

Where it cannot be the same: swm's costs come from its own `LeWM.rollout` (the same weights, a
different order of floating-point operations: embeddings and predictions agree to ~1e-6, so an
elite set can differ where two candidates' costs tie to that precision); swm gives the policy
one observed frame (no frame stacking in `World`), hence ``history=1``; swm counts a start that
already meets the goal only if it still does after the first step. Measured agreement:
`benchmarks/swm_harness.py` and docs/results.md.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from jepax.errors import UsageError


def swm_dataset(corpus: Path, manifest: dict, swm, keys: tuple[str, ...] | None = None):
    """swm's own dataset over the corpus's shards, and the map jepax episode id -> swm episode.

    Returns:
        dataset: `ConcatDataset` of one `HDF5Dataset` per shard (in manifest order), the
            per-row columns `keys` (an adapter's `swm_keys`; default ``pixels``,
            ``sim_state``).
        episode_index: dict, jepax episode id -> index of that episode in `dataset`.
    """
    import gc

    from jepax.envs.lewm.base import SwmHarnessed

    keys = SwmHarnessed.swm_keys if keys is None else keys
    gc.collect()  # a finished training set of this process still holding its shards open
    parts = []
    for s in manifest["shards"]:
        path = Path(corpus) / s["file"]
        try:
            parts.append(swm.HDF5Dataset(path=str(path), keys_to_load=list(keys)))
        except OSError as e:
            _close(parts)
            raise UsageError(
                f"swm's reader cannot open {path} ({e}): the shard is open elsewhere in this "
                "process; run harness=swm in a process of its own (`jepax control`)"
            ) from None
    first = np.cumsum([0] + [len(p.lengths) for p in parts])
    episode_index = {
        i: int(first[e["shard"]] + e["index"]) for i, e in enumerate(manifest["episodes"])
    }
    return swm.ConcatDataset(parts), episode_index


def close_swm_dataset(dataset) -> None:
    """Close the shard files swm's readers opened (in SWMR mode: while they stay open, an
    ordinary `h5py.File` of the same shard in this process is refused)."""
    _close(dataset.datasets)


def _close(parts: list) -> None:
    for part in parts:
        if part.h5_file is not None:
            part.h5_file.close()
            part.h5_file = None


def _frame_wrapper(adapter, trace: dict):
    """A gymnasium wrapper whose `render()` is the adapter's frame of the env's state (placed
    below swm's `MegaWrapper`, whose PIL resize of an (S, S) frame to (S, S) is a copy); it
    prepares the env as the adapter prepares its own (`swm_prepare`) and hands it actions in the
    adapter's dtype (`action_dtype`: the same values). It also writes into
    `trace` what the outcome record reports: env steps taken, the step of the first
    ``terminated`` and the state after the last step."""
    import gymnasium as gym

    class CorpusFrames(gym.Wrapper):
        def __init__(self, env):
            super().__init__(env)
            adapter.swm_prepare(env.unwrapped)

        def render(self):
            return adapter.swm_render(self.env.unwrapped)

        def close(self):
            adapter.swm_close(self.env.unwrapped)
            super().close()

        def step(self, action):
            out = self.env.step(np.asarray(action, adapter.action_dtype))
            trace["steps"] += 1
            if out[2] and trace["success_step"] is None:
                trace["success_step"] = trace["steps"]
            trace["final_state"] = adapter.state_of(self.env.unwrapped)
            return out

    return CorpusFrames


def _image_transform():
    """What jepax's encoder does to a uint8 frame before its ViT (ImageNet statistics), for
    swm's `WorldModelPolicy(transform=...)`: (3, S, S) uint8 -> (3, S, S) float32."""
    import torch

    from jepax.models.vit import IMAGENET_MEAN, IMAGENET_STD

    mean = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(3, 1, 1)

    def transform(x):
        x = torch.as_tensor(x).as_subclass(torch.Tensor)
        return (x.float() / 255 - mean) / std

    return transform


def _quiet():
    """Swallow what swm prints on stdout (`CEMSolver.solve` prints its time at every plan);
    ``JEPAX_DEBUG=1`` lets it through."""
    import contextlib
    import io
    import os

    if os.environ.get("JEPAX_DEBUG", "") not in ("", "0"):
        return contextlib.nullcontext()
    return contextlib.redirect_stdout(io.StringIO())


def swm_cem_solver(CEMSolver, cost, search, device, seed: int, batch_size: int = 1):
    """swm's `CEMSolver` class with the budget of a jepax `SearchConfig` (samples, iterations,
    elites, initial std) over `cost` (anything with swm's ``get_cost``)."""
    return CEMSolver(
        cost,
        batch_size=batch_size,
        num_samples=search.samples,
        var_scale=search.init_std,
        n_steps=search.iterations,
        topk=search.elites,
        device=device,
        seed=seed,
    )


def check_swm_harness(c, adapter) -> None:
    """Refuse (one line) a control config swm's harness cannot run as asked."""
    from jepax.envs.lewm.base import SwmHarnessed

    if not isinstance(adapter, SwmHarnessed):
        raise UsageError(
            f"harness=swm runs stable-worldmodel's environments (Push-T, Two-Room, "
            f"OGBench-Cube, Reacher); {adapter.name} is not one: use harness=jepax"
        )
    if c.planner.name != "cem" or c.planner.search.select != "mean" or c.planner.search.clip:
        raise UsageError(
            "harness=swm plans with stable-worldmodel's CEMSolver: use planner=cem_lewm (its "
            "settings: select=mean, clip=false)"
        )
    if c.planner.prior is not None:
        raise UsageError("harness=swm plans in action space: planner.prior must be null")
    if c.history != 1:
        raise UsageError(
            f"harness=swm gives the policy one observed frame (swm's World stacks none): set "
            f"history=1 (got {c.history})"
        )
    if not c.run:
        raise UsageError("harness=swm needs run=<run dir> (its model, exported for swm)")


def evaluate_in_swm(c, corpus: Path, m: dict, scenarios: list, adapter, device: str, log=print):
    """The scenarios of a LeWM-protocol control config, each run by swm's `World.evaluate`.

    Args:
        c: the `LeWMControlConfig` (planner=cem_lewm, history=1; `check_swm_harness`).
        corpus, m: the corpus and its manifest.
        scenarios: jepax's draw (`Scenario` list).
        adapter: a live `SwmHarnessed` adapter of the corpus's suite (its gym id, frames and
            callables).
        device: where the model and the solver run.

    Returns:
        (records, settings): one outcome record per scenario (the scenario's fields,
        `success`, `success_step`: env steps to the first ``terminated`` or None, `steps`
        taken (swm stops a scenario at its success), `final_state`: the `sim_state` after
        them, `wall_s`) and the harness settings to store in the protocol.
    """
    import tempfile

    import torch

    from jepax.envs.lewm.swm import load_swm_harness
    from jepax.models.lewm_interop import ExportConfig, export_checkpoint

    swm = load_swm_harness()
    layout = m["action"]
    frameskip, size = layout["frameskip"], m["image_size"]
    if c.scenarios.goal_offset % frameskip or c.scenarios.budget % frameskip:
        raise UsageError(
            f"scenarios.goal_offset and scenarios.budget must be multiples of the corpus's "
            f"frameskip {frameskip}"
        )
    with tempfile.TemporaryDirectory() as tmp:  # the export lives only as long as its load
        folder = export_checkpoint(ExportConfig(run=c.run, out=str(Path(tmp) / "swm")))
        model = swm.load_pretrained(str(folder)).to(device).eval()
    from jepax.eval.control.single_task import start_and_goal_states

    # read before swm's readers open the shards (they hold them in SWMR mode, which refuses an
    # ordinary open in this process)
    goal_states = [start_and_goal_states(corpus, m, sc)[1] for sc in scenarios]
    dataset, episode_index = swm_dataset(corpus, m, swm, adapter.swm_keys)
    trace: dict = {}
    world = swm.World(
        adapter.gym_id,
        num_envs=1,
        image_shape=(size, size),
        max_episode_steps=c.scenarios.budget,
        pre_wrappers=[_frame_wrapper(adapter, trace)],
        disable_env_checker=True,  # as jepax's adapters make it (the checker only warns)
        **adapter.swm_make_kwargs(),
    )
    transform = _image_transform()
    s = c.planner.search
    plan = swm.PlanConfig(
        horizon=c.planner.horizon,
        receding_horizon=c.planner.receding_horizon,
        history_len=1,
        action_block=frameskip,
        warm_start=False,  # jepax's MPC starts every plan from the zero mean
    )
    records, t0 = [], time.time()
    try:
        for k, sc in enumerate(scenarios):
            solver = swm_cem_solver(swm.CEMSolver, model, s, device, seed=sc.id)
            world.set_policy(
                swm.WorldModelPolicy(
                    solver, plan, transform={"pixels": transform, "goal": transform}
                )
            )
            trace.update(steps=0, success_step=None, final_state=None)
            t = time.time()
            with torch.inference_mode(), _quiet():
                result = world.evaluate(
                    dataset=dataset,
                    episodes_idx=[episode_index[sc.episode]],
                    start_steps=[sc.start_row],
                    goal_offset=sc.goal_row - sc.start_row,  # rows: frameskip env steps each
                    eval_budget=c.scenarios.budget,
                    callables=adapter.swm_callables(c.scenarios.seed, goal_states[k]),
                )
            records.append(
                {
                    **sc.to_json(),
                    "success": bool(result["episode_successes"][0]),
                    "success_step": trace["success_step"],
                    "steps": trace["steps"],
                    "final_state": np.asarray(trace["final_state"], np.float64).tolist(),
                    "wall_s": time.time() - t,
                }
            )
            if (k + 1) % max(1, len(scenarios) // 10) == 0 or k + 1 == len(scenarios):
                done = np.mean([r["success"] for r in records])
                log(
                    f"control {c.planner.name} (swm harness): {k + 1}/{len(scenarios)} "
                    f"scenarios, success so far {done:.2f} ({time.time() - t0:.0f}s)"
                )
    finally:
        world.close()
        close_swm_dataset(dataset)
    settings = {
        "harness": "swm",
        "plan_config": {
            "horizon": plan.horizon,
            "receding_horizon": plan.receding_horizon,
            "history_len": plan.history_len,
            "action_block": plan.action_block,
            "warm_start": plan.warm_start,
        },
        "solver": {
            "num_samples": s.samples,
            "var_scale": s.init_std,
            "n_steps": s.iterations,
            "topk": s.elites,
            "seed": "the scenario id",
        },
    }
    return records, settings
