"""Structured config of `jepax probe <kind>` (presets live in conf/probe/*.yaml).

The paper's probe protocols (Appendix C) are the defaults. Fields whose default depends on the
protocol (`steps`, `batch`, `head`, `cosine`) default to ``None`` and are filled from one table,
:data:`FIT_DEFAULTS`, by :func:`resolve_fit`; an explicit value always wins. The resolved values
(never the ``None`` placeholders) are what a probe writes into its ``protocol`` record.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from jepax.conf import DEFAULT_PRESET

PROBE_KINDS = ("forecast", "decode", "rank")
"""Probe kinds that `jepax probe <kind>` runs on a latents file."""

FIT_DEFAULTS: dict[str, dict[str, object]] = {
    # Appendix C, "Fresh-predictor probe": the multi-task suite uses a direct head, 20k steps,
    # batch 512 and cosine decay; the single-task environments a residual head, 30k steps at
    # batch 256 (no schedule is stated, so the learning rate is constant).
    "multitask": {"head": "direct", "steps": 20_000, "batch": 512, "cosine": True},
    "singletask": {"head": "residual", "steps": 30_000, "batch": 256, "cosine": False},
    # Appendix C, "Manipulated-object decoding probe": 6000 steps at batch 1024.
    "decode": {"head": "direct", "steps": 6_000, "batch": 1024, "cosine": False},
}
"""Protocol-dependent defaults, the one place they are written."""


@dataclass
class SplitConfig:
    """The episode-level fit/evaluation split used when the latents file has no `split`."""

    eval_fraction: float = 0.2
    """Fraction of episodes held out for evaluation (the paper does not state it; at least one
    episode is held out and at least one is kept for fitting)."""
    seed: int = 0
    """Seed of the split's permutation of episode ids. Shared by every probe kind so that the
    forecast, decode and rank probes of one latents file see the same partition."""


@dataclass
class ProbeFitConfig:
    """The probe network and its optimisation (forecast and rank probes; decode reads the fit
    fields: steps, batch, cosine, lr, weight_decay, width, depth, seeds)."""

    protocol: str = "auto"
    """multitask | singletask | auto: which of the paper's forecast protocols fills the ``None``
    fields below. ``auto`` is singletask for latents of a LeWM single-task corpus (read from the
    latents file's sidecar ``<file>.json``) and multitask otherwise. The decode probe has its
    own protocol and ignores this field."""
    head: str | None = None
    """residual | direct. Residual predicts z_{t+1} = z_t + MLP(x); direct predicts MLP(x).
    Default: direct for multitask, residual for singletask."""
    steps: int | None = None
    """Optimiser steps. Default: 20,000 (multitask), 30,000 (singletask), 6,000 (decode)."""
    batch: int | None = None
    """Batch size (sampled uniformly with replacement). Default: 512, 256, 1024 respectively."""
    cosine: bool | None = None
    """Cosine decay of the learning rate to 0 over `steps`. Default: on for multitask only."""
    lr: float = 1.0e-3
    """AdamW learning rate."""
    weight_decay: float = 1.0e-5
    """AdamW weight decay."""
    width: int = 512
    """Hidden width of the MLP."""
    depth: int = 3
    """Number of linear layers of the MLP (3: in -> width -> width -> out, GELU between)."""
    history: int = 3
    """H: latents (and aligned action chunks) in the forecast probe's input."""
    horizon: int = 20
    """Autoregressive rollout length; drift is reported for h = 1..horizon. Evaluation episodes
    shorter than history + horizon rows contribute no start points (reported in the protocol)."""
    seeds: list[int] = field(default_factory=lambda: [0])
    """Probe seeds (initialisation and batch sampling); results are means over seeds, with the
    per-seed values and the sample SD beside them."""
    eval_batch: int = 4096
    """Rows per forward pass at evaluation (memory only; results do not depend on it)."""


@dataclass
class EncodeConfig:
    """How `jepax probe latents` encodes a corpus."""

    splits: list[str] = field(default_factory=lambda: ["train", "test"])
    """Corpus splits to encode; training-split episodes are marked fit, the others evaluate."""
    batch: int = 256
    """Frames per encoder call."""
    device: str = "auto"
    """auto | cpu | cuda (bf16 autocast on CUDA)."""
    max_episodes: int | None = None
    """Encode at most this many episodes (quick checks)."""


@dataclass
class RankConfig:
    """Rank-controlled forecastability (Appendix C, Table 8)."""

    ks: list[int] = field(default_factory=lambda: [57, 32, 16, 8])
    """Numbers of leading principal components to project onto; k >= D is skipped with a note."""
    native: bool = True
    """Also fit the probe on the unprojected latents (Table 8's "None (native)" row)."""


@dataclass
class ImagineConfig:
    """Imagined trajectories under the recorded expert actions (Appendix C, Figure 9;
    `jepax probe imagine`). The state decoder's fit reads the `probe` fields with the decode
    protocol (steps, batch, lr, weight_decay, width, depth; one seed)."""

    split: str = "test"
    """Corpus split of the evaluation episodes (the decoder is always fitted on `train`)."""
    episodes: int = 8
    """Evaluate at most this many episodes of `split` (after the `configs` filter), in episode-id
    order; the first one is plotted (and rendered)."""
    configs: list[str] = field(default_factory=list)
    """Only episodes of these configurations (e.g. [stack-eraser-on-block]); empty: all."""
    cycle: int = 5
    """Rows per planning cycle: the planner's executed segment of 5 macro-steps (25 actions)."""
    cycles: int = 3
    """Planning cycles per episode, starting at rows 0, cycle, 2*cycle, ...; a cycle whose
    terminal row lies past the episode's end is dropped (counted in the protocol)."""
    history: int = 3
    """Observed rows given to the predictor at a cycle's start (capped at the model's history H
    and at the rows observed so far, as in `jepax control`)."""
    fit_episodes: int | None = None
    """Fit the state decoder on at most this many training episodes (quick checks); None: all."""
    render: bool = True
    """Also write the decoded states back into the simulator and render them beside the true
    frames for the first episode (`imagine_render.png`, Figure 7 style)."""
    render_size: int = 128
    """Side of the rendered frames (px)."""


@dataclass
class ProbeConfig:
    """`jepax probe <kind> latents=<file> out=<dir> [key=value ...]`."""

    kind: str = "forecast"
    """Which probe: latents | forecast | decode | rank | imagine (the first positional token of
    `jepax probe`)."""
    preset: str = DEFAULT_PRESET
    """smoke | tiny | paper: probe budgets only (paper = the paper's protocol)."""
    latents: str | None = None
    """The latents file (.npz, layout in jepax.eval.probes.latents)."""
    out: str | None = None
    """Output directory for <kind>.json (default: a new directory under runs/); for
    `probe latents`, the latents file to write."""
    run: str | None = None
    """`probe latents` / `probe imagine`: a run directory (its deploy/) or a LeWM checkpoint
    folder."""
    data: str | None = None
    """`probe latents` / `probe imagine`: the corpus to encode."""
    allow_partial: bool = False
    """`probe latents` / `probe imagine`: accept a run that has not finished its training
    budget (refused otherwise)."""
    encode: EncodeConfig = field(default_factory=lambda: EncodeConfig())
    progress: bool = True
    """Print training progress (about every tenth of the steps) to stderr."""
    split: SplitConfig = field(default_factory=SplitConfig)
    probe: ProbeFitConfig = field(default_factory=ProbeFitConfig)
    rank: RankConfig = field(default_factory=RankConfig)
    imagine: ImagineConfig = field(default_factory=ImagineConfig)


@dataclass
class ResolvedFit:
    """A :class:`ProbeFitConfig` with every protocol default filled in (see :func:`resolve_fit`)."""

    protocol: str
    head: str
    steps: int
    batch: int
    cosine: bool
    lr: float
    weight_decay: float
    width: int
    depth: int
    history: int
    horizon: int
    seeds: list[int]
    eval_batch: int

    def to_dict(self) -> dict:
        return asdict(self)


def resolve_fit(
    cfg: ProbeFitConfig, task: str = "forecast", protocol: str | None = None
) -> ResolvedFit:
    """Fill the protocol-dependent ``None`` fields of ``cfg`` from :data:`FIT_DEFAULTS`.

    Args:
        cfg: the `probe` node (a dataclass or an OmegaConf node with the same fields); never
            modified.
        task: ``"forecast"`` (protocol from ``cfg.protocol``) or ``"decode"``.
        protocol: the forecast protocol to use instead of ``cfg.protocol`` (what ``auto``
            resolved to, `jepax.eval.probes.dispatch.auto_protocol`).

    Returns:
        The resolved, validated fit settings.

    Raises:
        ValueError: an unknown protocol / head, or a non-positive size.
    """
    if task == "decode":
        protocol = "decode"
    elif task == "forecast":
        protocol = str(protocol or cfg.protocol)
        if protocol == "auto":  # no latents file to look at here (see `probe.auto_protocol`)
            protocol = "multitask"
        if protocol not in ("multitask", "singletask"):
            raise ValueError(f"probe.protocol must be multitask or singletask, got {protocol!r}")
    else:
        raise ValueError(f"task must be forecast or decode, got {task!r}")
    d = FIT_DEFAULTS[protocol]

    def pick(name: str):
        v = getattr(cfg, name)
        return d[name] if v is None else v

    r = ResolvedFit(
        protocol=protocol,
        head=str(pick("head")),
        steps=int(pick("steps")),
        batch=int(pick("batch")),
        cosine=bool(pick("cosine")),
        lr=float(cfg.lr),
        weight_decay=float(cfg.weight_decay),
        width=int(cfg.width),
        depth=int(cfg.depth),
        history=int(cfg.history),
        horizon=int(cfg.horizon),
        seeds=[int(s) for s in cfg.seeds],
        eval_batch=int(cfg.eval_batch),
    )
    if r.head not in ("residual", "direct"):
        raise ValueError(f"probe.head must be residual or direct, got {r.head!r}")
    for name in ("steps", "batch", "width", "depth", "history", "horizon", "eval_batch"):
        if getattr(r, name) < 1:
            raise ValueError(f"probe.{name} must be >= 1, got {getattr(r, name)}")
    if r.depth < 2:
        raise ValueError(f"probe.depth counts linear layers and must be >= 2, got {r.depth}")
    if not r.seeds:
        raise ValueError("probe.seeds must list at least one seed")
    return r
