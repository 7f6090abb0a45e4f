"""`jepax probe imagine`: imagined trajectories under the recorded expert actions.

    jepax probe imagine run=runs/jepax data=runs/corpus-tiny out=runs/jepax/imagine
    jepax probe imagine run=... data=... out=... imagine.configs=[stack-eraser-on-block] \\
        imagine.episodes=1 probe.steps=2000

Appendix C, "Imagined trajectories under a fixed action sequence" (Figure 9; Figure 7 for the
render). The model predicts in latent space, so a state decoder (the decoding probe's MLP,
:mod:`jepax.eval.probes.mlp`) is fitted on frozen latents of training-split episodes only,
mapping one latent z to y = [manipulated-object (slot 0) position, effector (tool-centre)
position], (6,) in metres. Inputs and targets are standardised with fit statistics; predictions
are mapped back.

For each evaluation episode and planning cycle c (start row s = c * cycle, cycle = 5 rows: the
planner's executed 25-action segment), the model's own predictor is rolled from the observed
history (rows s - H0 + 1 .. s, H0 = min(history, H, s + 1)) over the recorded expert chunks
``action[s - H0 + 1 : s + cycle]``, giving latents for rows s + 1 .. s + cycle. They are decoded
and compared with the true positions of those rows. The terminal error is the Euclidean error of
the decoded object position at row s + cycle, in cm; the same decoder applied to the encoded
true frame of that row gives the decoder's own error there (the floor a perfect predictor
reaches).

Shapes: T rows of an episode, D latent, A action chunk (25), N = cycle predicted rows.
"""

from __future__ import annotations

import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import h5py
import numpy as np
import torch

from jepax.data.batch import CHUNK
from jepax.data.corpus import CorpusError, iter_episodes, open_corpus
from jepax.eval.probes.config import ImagineConfig, ResolvedFit
from jepax.eval.probes.decode import r2_groups
from jepax.eval.probes.encode import encode_frames, load_deployed
from jepax.eval.probes.forecast import fit_standardizer
from jepax.eval.probes.mlp import MLP, train_probe

STATE_GROUPS = {"object_pos": [0, 1, 2], "effector_pos": [3, 4, 5]}
"""Columns of the decoded state y (metres)."""
OBJ = slice(0, 3)
EE = slice(3, 6)
RENDER_SETTLE_STEPS = 200
"""Physics steps that carry the hand to a decoded tool-centre position before a render."""


class RolloutModel(Protocol):
    """What the probe needs from a world model (``VisualWorldModel`` satisfies it)."""

    history: int

    def rollout(self, z0_hist: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """(..., H0, D), (..., H0 - 1 + N, A) -> (..., N, D)."""
        ...


@dataclass
class Episode:
    """The corpus rows of one episode that the probe reads.

    Attributes:
        id: episode id in the manifest.
        config: its configuration name.
        z: (T, D) latents of its frames.
        action: (T, A) the chunk applied at each row.
        state: (T, 6) true [object position, effector position] in metres.
        sim_state: (T, ns) simulator states (evaluation episodes only, for the render).
        pixels: (T, S, S, 3) uint8 frames (evaluation episodes only).
    """

    id: int
    config: str
    z: np.ndarray
    action: np.ndarray
    state: np.ndarray
    sim_state: np.ndarray | None = None
    pixels: np.ndarray | None = None


class StateDecoder:
    """z (M, D) -> y (M, 6) in metres: a fitted MLP between fit-set standardisers."""

    def __init__(self, mlp: MLP, z_mean, z_sd, y_mean, y_sd) -> None:
        self.mlp = mlp.eval()
        self.z_mean, self.z_sd, self.y_mean, self.y_sd = z_mean, z_sd, y_mean, y_sd

    @torch.no_grad()
    def __call__(self, z: np.ndarray, batch: int = 4096) -> np.ndarray:
        if z.ndim != 2 or z.shape[1] != len(self.z_mean):
            raise ValueError(f"expected latents (M, {len(self.z_mean)}), got {z.shape}")
        x = torch.from_numpy(((z - self.z_mean) / self.z_sd).astype(np.float32))
        out = [self.mlp(c) for c in x.split(batch)] if len(x) else [torch.zeros(0, 6)]
        return torch.cat(out).numpy().astype(np.float64) * self.y_sd + self.y_mean


def fit_state_decoder(
    z: np.ndarray, y: np.ndarray, fit: ResolvedFit, seed: int, *, progress: bool = False
) -> tuple[StateDecoder, dict]:
    """Fit the state decoder on (z (M, D), y (M, 6)); returns it and the training record."""
    if len(z) != len(y) or y.shape[1:] != (6,):
        raise ValueError(f"expected z (M, D) and y (M, 6), got {z.shape} and {y.shape}")
    all_rows = np.ones(len(z), bool)
    zm, zsd = fit_standardizer(z, all_rows)
    ym, ysd = fit_standardizer(y, all_rows)
    x = torch.from_numpy(((z - zm) / zsd).astype(np.float32))
    t = torch.from_numpy(((y - ym) / ysd).astype(np.float32))
    g = torch.Generator().manual_seed(seed)
    mlp = MLP(z.shape[1], 6, fit.width, fit.depth, g)

    def loss_fn(idx: torch.Tensor) -> torch.Tensor:
        return (mlp(x[idx]) - t[idx]).pow(2).mean()

    tr = train_probe(mlp, loss_fn, len(z), fit, g, progress=progress, label="state decoder")
    return StateDecoder(mlp, zm, zsd, ym, ysd), tr


def cycle_starts(length: int, cycle: int, cycles: int) -> list[int]:
    """Start rows 0, cycle, 2 cycle, ... of the cycles whose terminal row exists."""
    return [c * cycle for c in range(cycles) if c * cycle + cycle <= length - 1]


@torch.no_grad()
def imagine_cycle(
    model: RolloutModel,
    decoder: StateDecoder,
    ep: Episode,
    start: int,
    cycle: int,
    history: int,
    device: str = "cpu",
) -> dict:
    """Roll the predictor over one cycle's recorded chunks and compare decoded with true states.

    Rows start .. start + cycle (N + 1 of them) are reported; index 0 is the observed start row
    (decoded from its encoded frame), indices 1..N the predicted rows.

    Returns:
        ``start_row``, ``history`` (H0 used), ``rows``, ``true`` / ``imagined`` /
        ``decoded_observed`` ((N + 1, 6) lists, metres: truth, decoded prediction, decoder on
        the encoded true frames), ``error_cm`` (N + 1 object errors of ``imagined``),
        ``terminal_error_cm``, ``terminal_effector_error_cm``, ``first_step_error_cm`` and
        ``decoder_terminal_error_cm`` (the decoder's own object error at the terminal row).
    """
    T = len(ep.z)
    if start < 0 or start + cycle > T - 1:
        raise ValueError(f"cycle [{start}, {start + cycle}] does not fit an episode of {T} rows")
    h0 = min(history, model.history, start + 1)
    first = start - h0 + 1
    z_hist = torch.from_numpy(ep.z[first : start + 1]).float().to(device)[None]  # (1, H0, D)
    acts = torch.from_numpy(ep.action[first : start + cycle]).float().to(device)[None]
    pred = model.rollout(z_hist, acts)[0].float().cpu().numpy()  # (N, D)
    if pred.shape != (cycle, ep.z.shape[1]):
        raise ValueError(f"rollout returned {pred.shape}, expected ({cycle}, {ep.z.shape[1]})")
    rows = np.arange(start, start + cycle + 1)
    observed = decoder(ep.z[rows])
    imagined = np.concatenate([observed[:1], decoder(pred)], 0)
    true = ep.state[rows].astype(np.float64)
    err = 100 * np.linalg.norm(imagined[:, OBJ] - true[:, OBJ], axis=1)
    floor = 100 * np.linalg.norm(observed[-1, OBJ] - true[-1, OBJ])
    return {
        "start_row": int(start),
        "history": int(h0),
        "rows": rows.tolist(),
        "true": true.tolist(),
        "imagined": imagined.tolist(),
        "decoded_observed": observed.tolist(),
        "error_cm": err.tolist(),
        "terminal_error_cm": float(err[-1]),
        "terminal_effector_error_cm": float(100 * np.linalg.norm(imagined[-1, EE] - true[-1, EE])),
        "first_step_error_cm": float(err[1]),
        "decoder_terminal_error_cm": float(floor),
    }


# ------------------------------------------------------------------------------ corpus


def _select(m: dict, c: ImagineConfig) -> list[int]:
    if c.split not in m["splits"]:
        raise ValueError(f"imagine.split must be one of {sorted(m['splits'])}, got {c.split!r}")
    unknown = set(c.configs) - set(m["configs"])
    if unknown:
        raise ValueError(f"imagine.configs {sorted(unknown)} not in the corpus ({m['configs']})")
    ids = sorted(m["splits"][c.split])
    if c.configs:
        ids = [i for i in ids if m["episodes"][i]["config"] in c.configs]
    if not ids:
        raise ValueError(f"no {c.split} episodes of configurations {list(c.configs) or 'any'}")
    return ids[: c.episodes]


def read_episodes(
    data: Path, m: dict, ids: list[int], model, batch: int, device: str, full: bool
) -> list[Episode]:
    """Encode and read episodes ``ids`` (``full``: also their sim states and frames)."""
    eps: dict[int, Episode] = {}
    for i, h, r in iter_episodes(data, m, ids):
        pixels = h["pixels"][r]
        eps[i] = Episode(
            id=i,
            config=m["episodes"][i]["config"],
            z=encode_frames(model, pixels, batch, device),
            action=h["action"][r].astype(np.float32),
            state=np.concatenate([h["obj_pos"][r][:, 0], h["ee_pos"][r]], 1).astype(np.float64),
            sim_state=h["sim_state"][r] if full else None,
            pixels=pixels if full else None,
        )
    return [eps[i] for i in ids]


# ------------------------------------------------------------------------------ figures


def plot_heights(ep: Episode, cycles: list[dict], path: Path, title: str = "") -> Path:
    """Figure 9 style: decoded object height vs ground truth, one panel per planning cycle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(1, len(cycles))
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 2.8), sharey=True, squeeze=False)
    for ax, cyc in zip(axes[0], cycles, strict=False):
        rows = cyc["rows"]
        z = {k: 100 * np.asarray(cyc[k])[:, 2] for k in ("true", "imagined", "decoded_observed")}
        ax.plot(rows, z["true"], "k-o", ms=3, label="ground truth")
        ax.plot(rows, z["imagined"], "C1-o", ms=3, label="imagined (rollout)")
        ax.plot(rows, z["decoded_observed"], "C0:", label="decoded observed")
        ax.set_title(
            f"cycle {cyc['cycle'] + 1}: terminal {cyc['terminal_error_cm']:.1f} cm", fontsize=9
        )
        ax.set_xlabel("row (5 env steps)")
    axes[0][0].set_ylabel("object height (cm)")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(title or f"episode {ep.id} ({ep.config})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _pose_env(env, sim_state: np.ndarray, y: np.ndarray, settle_steps: int) -> None:
    """Restore ``sim_state``, then show the object (slot 0) at y[:3] and the tool centre near
    y[3:] (metres); see `TabletopEnv.pose_for_display`."""
    env.set_state(sim_state)
    env.pose_for_display({0: y[:3]}, y[3:6], settle_steps)


def render_strip(
    ep: Episode, cycles: list[dict], data: Path, m: dict, size: int, path: Path
) -> Path:
    """Figure 7 style: true (restored) frames above imagined ones, each cycle's predicted rows."""
    import imageio.v2 as imageio

    from jepax.envs.tabletop.env import TabletopEnv
    from jepax.envs.tabletop.tasks.base import get_config

    shard = m["shards"][m["episodes"][ep.id]["shard"]]["file"]
    with h5py.File(data / shard, "r") as h:
        camera = str(h.attrs.get("camera", "front"))
    env = TabletopEnv(get_config(ep.config).asset_names, image_size=size, camera=camera)
    try:
        top, bottom = [], []
        for cyc in cycles:
            for row, y in zip(cyc["rows"][1:], cyc["imagined"][1:], strict=True):
                env.set_state(ep.sim_state[row])
                top.append(env.render())
                _pose_env(env, ep.sim_state[row], np.asarray(y), RENDER_SETTLE_STEPS)
                bottom.append(env.render())
            sep = np.full((size, 4, 3), 255, np.uint8)  # white bar between cycles
            top.append(sep)
            bottom.append(sep)
    finally:
        env.close()
    top_row, bottom_row = np.concatenate(top[:-1], 1), np.concatenate(bottom[:-1], 1)
    gap = np.full((4, top_row.shape[1], 3), 255, np.uint8)
    imageio.imwrite(path, np.concatenate([top_row, gap, bottom_row], 0))
    return path


# ------------------------------------------------------------------------------ probe


def imagine_probe(
    run: str | Path,
    data: str | Path,
    out: str | Path,
    c: ImagineConfig,
    fit: ResolvedFit,
    *,
    batch: int = 256,
    device: str = "cpu",
    progress: bool = False,
) -> dict:
    """Fit the state decoder, roll the predictor per planning cycle, write the figures.

    Args:
        run: run directory (its deploy/) or LeWM checkpoint folder.
        data: the corpus.
        out: directory for ``imagine.png`` (and ``imagine_render.png``).
        c: episodes, cycles and render settings.
        fit: the decoder's fit (decode protocol; exactly one seed).
        batch: frames per encoder call.
        device: cpu | cuda.
        progress: print the decoder's training progress.

    Returns:
        The ``imagine.json`` record (``episodes``, ``mean_terminal_error_cm``, ``decoder``,
        ``figures``, ``protocol``).
    """
    t0 = time.perf_counter()
    if len(fit.seeds) != 1:
        raise ValueError(f"imagine fits one state decoder; give probe.seeds=[s], got {fit.seeds}")
    for name in ("episodes", "cycle", "cycles", "history", "render_size"):
        if getattr(c, name) < 1:
            raise ValueError(f"imagine.{name} must be >= 1, got {getattr(c, name)}")
    data, out = Path(data), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    m = open_corpus(data)
    model = load_deployed(run, device)
    size = model.cfg.vision.image_size
    if m["image_size"] != size:
        raise CorpusError(f"{data}: {m['image_size']} px frames, the model expects {size} px")
    fit_ids = sorted(m["splits"]["train"])[: c.fit_episodes]
    eval_ids = _select(m, c)
    fit_eps = read_episodes(data, m, fit_ids, model, batch, device, full=False)
    eval_eps = read_episodes(data, m, eval_ids, model, batch, device, full=True)

    z_fit = np.concatenate([e.z for e in fit_eps])
    y_fit = np.concatenate([e.state for e in fit_eps])
    decoder, tr = fit_state_decoder(z_fit, y_fit, fit, fit.seeds[0], progress=progress)
    z_ev = np.concatenate([e.z for e in eval_eps])
    y_ev = np.concatenate([e.state for e in eval_eps])
    pred_ev = decoder(z_ev)
    cols = {str(i): [i] for i in range(6)}
    dec = {
        "r2": r2_groups(pred_ev, y_ev, STATE_GROUPS),
        "r2_per_column": list(r2_groups(pred_ev, y_ev, cols).values()),
        "error_cm": {
            g: float(100 * np.linalg.norm(pred_ev[:, s] - y_ev[:, s], axis=1).mean())
            for g, s in (("object_pos", OBJ), ("effector_pos", EE))
        },
        "fit_episodes": len(fit_ids),
        "fit_rows": int(len(z_fit)),
        "eval_rows": int(len(z_ev)),
        **tr,
    }

    episodes, dropped = [], []
    for ep in eval_eps:
        starts = cycle_starts(len(ep.z), c.cycle, c.cycles)
        if len(starts) < c.cycles:
            dropped.append({"episode": ep.id, "length": len(ep.z), "cycles": len(starts)})
        cyc = [
            {"cycle": k, **imagine_cycle(model, decoder, ep, s, c.cycle, c.history, device)}
            for k, s in enumerate(starts)
        ]
        term = [x["terminal_error_cm"] for x in cyc]
        episodes.append(
            {
                "episode": ep.id,
                "config": ep.config,
                "length": len(ep.z),
                "cycles": cyc,
                "mean_terminal_error_cm": float(np.mean(term)) if term else float("nan"),
            }
        )
    all_cycles = [x for e in episodes for x in e["cycles"]]
    if not all_cycles:
        raise ValueError(
            f"no evaluation episode has {c.cycle + 1} rows for one cycle of {c.cycle} rows"
        )

    first = next(i for i, e in enumerate(episodes) if e["cycles"])
    figures = {
        "heights": str(
            plot_heights(eval_eps[first], episodes[first]["cycles"], out / "imagine.png")
        )
    }
    if c.render:
        figures["render"] = str(
            render_strip(
                eval_eps[first],
                episodes[first]["cycles"],
                data,
                m,
                c.render_size,
                out / "imagine_render.png",
            )
        )
    term = np.array([x["terminal_error_cm"] for x in all_cycles])
    d = fit.to_dict()
    for unused in ("head", "history", "horizon", "protocol"):  # forecast-only fields
        d.pop(unused)
    return {
        "mean_terminal_error_cm": float(term.mean()),
        "mean_terminal_effector_error_cm": float(
            np.mean([x["terminal_effector_error_cm"] for x in all_cycles])
        ),
        "max_first_step_error_cm": float(max(x["first_step_error_cm"] for x in all_cycles)),
        "mean_decoder_terminal_error_cm": float(
            np.mean([x["decoder_terminal_error_cm"] for x in all_cycles])
        ),
        "decoder": dec,
        "episodes": episodes,
        "figures": figures,
        "protocol": {
            "kind": "imagine",
            "run": str(Path(run).resolve()),
            "data": str(data.resolve()),
            "split": c.split,
            "configs": list(c.configs),
            "episodes": [e.id for e in eval_eps],
            "cycle_rows": c.cycle,
            "cycle_env_actions": c.cycle * CHUNK,
            "cycles": c.cycles,
            "cycles_evaluated": len(all_cycles),
            "short_episodes": dropped,
            "history": c.history,
            "model_history": int(model.history),
            "state": "[object slot 0 position (3), effector tool-centre position (3)], metres",
            "terminal_error": "Euclidean error of the decoded object position at the cycle's "
            "last row, cm, averaged over all evaluated cycles",
            "decoder_fit": {"split": "train", **d},
            "decoder_seed": fit.seeds[0],
            "render_settle_steps": RENDER_SETTLE_STEPS if c.render else None,
            "device": device,
            "torch": torch.__version__,
            "python": platform.python_version(),
            "threads": torch.get_num_threads(),
            "wall_s": time.perf_counter() - t0,
        },
    }
