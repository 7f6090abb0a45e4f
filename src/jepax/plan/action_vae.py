"""The unconditional action prior of z-CEM (Appendix G): a small VAE over action chunks.

A training chunk is M = 5 consecutive corpus rows of one training-split episode, each row the
chunk of 5 env actions x 5 dims applied at it: 125 values. Chunks never cross an episode end and
never include an episode's last row (zero padding: no action follows the last frame). The VAE
sees neither observations nor goals, so one prior serves every arm.

    encoder  125 -> 512 -> 512 -> 2 x 32   (mu, log sigma^2), GELU
    decoder   32 -> 512 -> 512 -> 125      linear output (planners clip to [-1, 1])
    loss     sum_125 (x - x_hat)^2 + beta * KL(q(u|x) || N(0, I)),  beta = 0.1

Reading of the paper: "reconstruction plus KL" does not say how the terms are reduced; here
the squared error is summed over the 125 values of a chunk (a unit-variance Gaussian
log-likelihood up to constants) and the KL over the 32 latent dims, both averaged over the
batch. Averaging the squared error over the 125 values instead would weight the KL 125x more
and collapse most of the latent. metrics.jsonl also reports the per-value MSE.

Written to ``<out>/action_prior/``::

    weights.pt          state dict of ``ActionVAE``
    config.json         architecture, training config, seed, corpus, git commit
    metrics.jsonl       one row per ``log_every`` steps (loss, recon, kl, mse, lr)
    action_prior.json   final evaluation on the train and val chunks, and the protocol

Usage::

    jepax train-action-prior data=<corpus> out=<dir> [preset=smoke|tiny|paper] [prior.steps=N]
    prior = load_action_prior("<dir>")          # ActionVAE in eval mode
    plans = prior.decode(u)                     # (..., 32) -> (..., 5, 25)

Shape letters: N chunks, M macro-steps per chunk (5), A action chunk of one row (25), L latent.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import h5py
import numpy as np
import torch
from torch import nn

from jepax.atomic import atomic_path
from jepax.data.batch import CHUNK_ACTION_DIM
from jepax.data.corpus import CorpusError, check_finite, open_corpus, write_json_atomic
from jepax.plan.config import ActionPriorConfig, ActionPriorRunConfig

PRIOR_DIR = "action_prior"


class ActionVAE(nn.Module):
    """VAE over flattened (M, A) action chunks; implements ``ActionDecoder``.

    Args:
        latent_dim: L (paper: 32).
        hidden: width of the two hidden layers of each MLP (paper: 512).
        macro_steps: M, corpus rows per chunk (paper: 5).
        chunk_dim: A, width of one row's action chunk (25).

    Initialization: PyTorch's default ``nn.Linear`` initialization; ``train_action_prior`` seeds
    it.
    """

    def __init__(
        self,
        latent_dim: int = 32,
        hidden: int = 512,
        macro_steps: int = 5,
        chunk_dim: int = CHUNK_ACTION_DIM,
    ) -> None:
        super().__init__()
        self.latent_dim = latent_dim
        self.hidden = hidden
        self.macro_steps = macro_steps
        self.chunk_dim = chunk_dim
        n = macro_steps * chunk_dim
        self.encoder = nn.Sequential(
            nn.Linear(n, hidden),
            nn.GELU(),
            nn.Linear(hidden, hidden),
            nn.GELU(),
            nn.Linear(hidden, 2 * latent_dim),
        )
        self.decoder = nn.Sequential(
            nn.Linear(latent_dim, hidden),
            nn.GELU(),
            nn.Linear(hidden, hidden),
            nn.GELU(),
            nn.Linear(hidden, n),
        )

    def arch(self) -> dict:
        """The constructor arguments (what config.json records)."""
        return {
            "latent_dim": self.latent_dim,
            "hidden": self.hidden,
            "macro_steps": self.macro_steps,
            "chunk_dim": self.chunk_dim,
        }

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(..., M, A) chunks -> mu, logvar: (..., L) each."""
        assert x.shape[-2:] == (self.macro_steps, self.chunk_dim), (
            f"chunks must be (..., {self.macro_steps}, {self.chunk_dim}), got {tuple(x.shape)}"
        )
        h = self.encoder(x.flatten(-2))
        mu, logvar = h.chunk(2, dim=-1)
        return mu, logvar

    def decode(self, u: torch.Tensor) -> torch.Tensor:
        """(..., L) latents -> (..., M, A) chunks (unclipped)."""
        assert u.shape[-1] == self.latent_dim, (
            f"latents must be (..., {self.latent_dim}), got {tuple(u.shape)}"
        )
        return self.decoder(u).unflatten(-1, (self.macro_steps, self.chunk_dim))

    def loss_terms(
        self, x: torch.Tensor, generator: torch.Generator | None = None
    ) -> dict[str, torch.Tensor]:
        """The named loss terms on a batch (reparameterized sample from ``generator``).

        Args:
            x: (N, M, A) chunks.
            generator: source of the reparameterization noise (on x's device).

        Returns:
            recon (summed squared error per chunk), kl (per chunk), mse (per value); batch means.
        """
        mu, logvar = self.encode(x)
        eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
        u = mu + (0.5 * logvar).exp() * eps
        err = (self.decode(u) - x).square().flatten(1)
        kl = 0.5 * (mu.square() + logvar.exp() - 1 - logvar).sum(-1)
        return {"recon": err.sum(-1).mean(), "kl": kl.mean(), "mse": err.mean()}


# ----------------------------------------------------------------------------------- data


def load_action_chunks(
    corpus: str | Path, split: str = "train", macro_steps: int = 5
) -> torch.Tensor:
    """All M-row action chunks of one split (every start row, stride 1).

    Args:
        corpus: corpus directory.
        split: "train" | "val" | "test".
        macro_steps: M.

    Returns:
        (N, M, A) float32 chunks; N may be 0 when no episode has M + 1 rows.
    """
    root = Path(corpus)
    m = open_corpus(root)
    if split not in m["splits"]:
        raise CorpusError(f"{root}: unknown split {split!r}; the corpus has {list(m['splits'])}")
    by_shard: dict[int, list[dict]] = {}
    for i in m["splits"][split]:
        ep = m["episodes"][i]
        by_shard.setdefault(ep["shard"], []).append(ep)
    chunks = []
    for si in sorted(by_shard):
        path = root / m["shards"][si]["file"]
        with h5py.File(path, "r") as f:
            if "action" not in f:
                raise CorpusError(f"{path}: no 'action' column")
            action = f["action"][:]
        if action.ndim != 2 or action.shape[1] != CHUNK_ACTION_DIM:
            raise CorpusError(
                f"{path}: 'action' is {action.shape}, expected (N, {CHUNK_ACTION_DIM})"
            )
        for ep in by_shard[si]:
            o, n = ep["offset"], ep["length"]
            rows = action[o : o + n - 1]  # the last row is zero padding
            check_finite(path, "action", rows, o)
            if len(rows) < macro_steps:
                continue
            win = np.lib.stride_tricks.sliding_window_view(rows, macro_steps, axis=0)
            chunks.append(np.moveaxis(win, -1, 1))  # (n - M, M, A)
    if not chunks:
        return torch.zeros(0, macro_steps, CHUNK_ACTION_DIM)
    return torch.from_numpy(np.concatenate(chunks).astype(np.float32))


# ------------------------------------------------------------------------------- training


def _cosine(total: int, min_frac: float):
    def f(step: int) -> float:
        return min_frac + (1 - min_frac) * 0.5 * (1 + math.cos(math.pi * min(step, total) / total))

    return f


@torch.no_grad()
def evaluate_prior(vae: ActionVAE, chunks: torch.Tensor) -> dict[str, float]:
    """Per-value reconstruction MSE of the posterior mean against two baselines.

    Args:
        vae: the prior.
        chunks: (N, M, A), N >= 1.

    Returns:
        recon_mse (decode(mu(x))), prior_mean_mse (decode(0), the prior's mean plan),
        data_mean_mse (the average chunk), kl (per chunk) and active_dims (latent dims whose
        average KL exceeds 0.01 nats).
    """
    mu, logvar = vae.encode(chunks)
    kl_dim = 0.5 * (mu.square() + logvar.exp() - 1 - logvar)
    zero = vae.decode(torch.zeros(1, vae.latent_dim))
    return {
        "chunks": len(chunks),
        "recon_mse": (vae.decode(mu) - chunks).square().mean().item(),
        "prior_mean_mse": (zero - chunks).square().mean().item(),
        "data_mean_mse": (chunks.mean(0, keepdim=True) - chunks).square().mean().item(),
        "kl": kl_dim.sum(-1).mean().item(),
        "active_dims": int((kl_dim.mean(0) > 0.01).sum()),
    }


def fit_action_vae(
    chunks: torch.Tensor,
    cfg: ActionPriorConfig,
    seed: int = 0,
    log=None,
) -> ActionVAE:
    """Train an ``ActionVAE`` on chunks with AdamW and cosine decay (plain torch: it is tiny).

    Deterministic given ``seed``: the initialization, the minibatch draws (uniform, with
    replacement) and the reparameterization noise all come from it.

    Args:
        chunks: (N, M, A) training chunks.
        cfg: architecture and budget.
        seed: the seed.
        log: optional callable receiving one metrics dict every ``cfg.log_every`` steps.

    Returns:
        The trained VAE, in eval mode.
    """
    if len(chunks) == 0:
        raise ValueError("no training chunks to fit the action prior on")
    if chunks.shape[1] != cfg.macro_steps:
        raise ValueError(f"chunks have {chunks.shape[1]} rows, config says {cfg.macro_steps}")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        vae = ActionVAE(cfg.latent_dim, cfg.hidden, cfg.macro_steps, chunks.shape[2])
    g = torch.Generator().manual_seed(seed)
    opt = torch.optim.AdamW(vae.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _cosine(cfg.steps, cfg.min_lr_frac))
    vae.train()
    acc: dict[str, float] = {}
    n_acc = 0
    for step in range(1, cfg.steps + 1):
        idx = torch.randint(len(chunks), (cfg.batch_size,), generator=g)
        terms = vae.loss_terms(chunks[idx], generator=g)
        loss = terms["recon"] + cfg.beta * terms["kl"]
        if not torch.isfinite(loss):
            raise FloatingPointError(f"action-prior loss is {loss.item()} at step {step}")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        lr = opt.param_groups[0]["lr"]
        opt.step()
        sched.step()
        for k, v in {"loss": loss, **terms}.items():
            acc[k] = acc.get(k, 0.0) + v.item()
        n_acc += 1
        if log is not None and (step % cfg.log_every == 0 or step == cfg.steps):
            log({"step": step, **{k: v / n_acc for k, v in acc.items()}, "lr": lr})
            acc, n_acc = {}, 0
    return vae.eval()


def train_action_prior(cfg: ActionPriorRunConfig) -> Path:
    """Train the prior on the corpus's training split and write ``<out>/action_prior/``.

    Args:
        cfg: the run config (``data`` and ``out`` set).

    Returns:
        The ``action_prior`` directory.
    """
    from jepax.identity import git_commit

    if not cfg.data:
        raise ValueError("train-action-prior needs data=<corpus directory>")
    if not cfg.out:
        raise ValueError("train-action-prior needs out=<directory>")
    p = cfg.prior
    train = load_action_chunks(cfg.data, "train", p.macro_steps)
    if len(train) == 0:
        raise CorpusError(
            f"{cfg.data}: no training episode has more than {p.macro_steps} action rows"
        )
    val = load_action_chunks(cfg.data, "val", p.macro_steps)
    out = Path(cfg.out) / PRIOR_DIR
    out.mkdir(parents=True, exist_ok=True)
    metrics = out / "metrics.jsonl"
    metrics.write_text("")
    t0 = time.perf_counter()
    print(f"action prior: {len(train)} train chunks, {len(val)} val chunks, {p.steps} steps")

    def log(row: dict) -> None:
        row["wall_s"] = round(time.perf_counter() - t0, 3)
        with metrics.open("a") as f:
            f.write(json.dumps(row) + "\n")
        if row["step"] % max(p.log_every, p.steps // 10) == 0 or row["step"] == p.steps:
            print(
                f"  step {row['step']}/{p.steps}: loss {row['loss']:.4f} recon {row['recon']:.4f}"
                f" kl {row['kl']:.3f} ({row['wall_s']:.0f}s)"
            )

    vae = fit_action_vae(train, p, seed=cfg.seed, log=log)
    wall = time.perf_counter() - t0
    config = {
        "model": vae.arch(),
        "train": dataclasses.asdict(p),
        "seed": cfg.seed,
        "preset": cfg.preset,
        "data": str(Path(cfg.data).resolve()),
        "git_commit": git_commit(),
    }
    result = {
        "train": evaluate_prior(vae, train),
        "val": evaluate_prior(vae, val) if len(val) else None,
        "wall_s": round(wall, 3),
        "protocol": (
            f"VAE (L={p.latent_dim}, 2x{p.hidden} MLPs) on {p.macro_steps}-row action chunks "
            "(stride 1, within training-split episodes, excluding each episode's padded last "
            f"row); loss = summed squared error + {p.beta} * KL; AdamW lr {p.lr}, wd "
            f"{p.weight_decay}, cosine decay, {p.steps} steps of {p.batch_size}, seed "
            f"{cfg.seed}. MSEs are per value, posterior mean, on all chunks of each split."
        ),
    }
    with atomic_path(out / "weights.pt") as tmp:
        torch.save(vae.state_dict(), tmp)
    write_json_atomic(out / "config.json", config)
    write_json_atomic(out / "action_prior.json", result)
    r = result["train"]
    print(
        f"action prior: train recon MSE {r['recon_mse']:.4f} vs decode(0) "
        f"{r['prior_mean_mse']:.4f}, {r['active_dims']}/{p.latent_dim} active dims"
    )
    return out


def load_action_prior(path: str | Path, map_location: str | torch.device = "cpu") -> ActionVAE:
    """Load a prior written by ``train_action_prior``.

    Args:
        path: the ``action_prior`` directory, or the directory holding it.
        map_location: device for the weights.

    Returns:
        The ``ActionVAE``, in eval mode with gradients disabled.
    """
    d = Path(path)
    if not (d / "weights.pt").exists() and (d / PRIOR_DIR / "weights.pt").exists():
        d = d / PRIOR_DIR
    for name in ("weights.pt", "config.json"):
        if not (d / name).exists():
            raise FileNotFoundError(
                f"{d}: no {name}; expected an action prior written by `jepax train-action-prior`"
            )
    arch = json.loads((d / "config.json").read_text()).get("model")
    expected = {"latent_dim", "hidden", "macro_steps", "chunk_dim"}
    if not isinstance(arch, dict) or set(arch) != expected:
        raise ValueError(f"{d / 'config.json'}: 'model' must hold exactly {sorted(expected)}")
    vae = ActionVAE(**arch)
    vae.load_state_dict(torch.load(d / "weights.pt", map_location=map_location, weights_only=True))
    return vae.eval().requires_grad_(False)
