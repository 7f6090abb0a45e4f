"""The run config: its schema (`RunConfig`, `TrainConfig`, `OptimConfig`), its composition from
the packaged YAML and a size preset (`compose_config`), its checks (`resolve_config`, with the
values ``train.loader``, ``train.optimizer_kernel`` and ``train.logger`` accept), the values a
run takes from its inputs rather than from the user (`Derived`), and what makes a run this run
(`training_identity`)."""

from __future__ import annotations

import copy
import importlib.util
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from jepax.conf import DEFAULT_PRESET
from jepax.curves import ConvergenceConfig, check_snapshot_cooldown, check_snapshot_fractions
from jepax.identity import HARDWARE_KEYS
from jepax.models.config import ModelConfig
from jepax.objectives import LossConfig, get_arm


@dataclass
class OptimConfig:
    """AdamW with linear warmup and cosine decay, stepped every optimizer step (Appendix G)."""

    lr: float = 7e-5
    """Peak learning rate (paper: 7e-5)."""
    weight_decay: float = 1e-3
    """AdamW weight decay, applied to every parameter as in LeWM (paper: 1e-3)."""
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    """AdamW betas (PyTorch defaults; the paper states none)."""
    warmup_frac: float = 0.05
    """Fraction of all optimizer steps spent in the linear warmup (the paper gives no length)."""
    min_lr_frac: float = 0.0
    """Final learning rate of the cosine, as a fraction of lr."""


@dataclass
class TrainConfig:
    """Loop, hardware and checkpointing settings."""

    epochs: int = 40
    """Training epochs (paper: 40); the budget unless ``steps`` is set."""
    steps: int | None = None
    """Budget in optimizer steps; when set it replaces ``epochs`` (the warmup + cosine schedule
    spans exactly these steps, and training stops after the last one, mid-epoch if need be)."""
    val_points: int = 20
    """Validations spread evenly over the budget (the last one at the final step): the
    validation curve of ``loss_curve.png`` and of the convergence verdict."""
    batch_size: int = 256
    """Global batch size, split evenly over devices x nodes (paper: 256)."""
    precision: str = "auto"
    """Lightning precision; "auto" is bf16-mixed on GPUs that support it, else 32-true."""
    grad_clip: float = 1.0
    """Gradient-norm clipping threshold (paper: 1.0)."""
    num_workers: int = 8
    """DataLoader worker processes per device."""
    frame_cache_mb: float = 1024
    """Hold a split's inflated frames in memory after their first read when all the copies
    (one per DataLoader worker, ``num_workers``) take at most this many MiB; 0: never. A small
    corpus (Two-Room tiny: 61 MiB) is then read from disk once instead of once per window per
    epoch (``WindowDataset``)."""
    accelerator: str = "auto"
    """Lightning accelerator: auto | cpu | gpu."""
    devices: Any = 1
    """Devices per node (an int, a list of ids, or "auto"); > 1 runs Lightning DDP."""
    num_nodes: int = 1
    """Nodes (multi-node DDP: launch one process per node with the usual env variables)."""
    strategy: str = "auto"
    """Lightning strategy; "auto" is DDP when devices x nodes > 1."""
    sync_batchnorm: bool = False
    """Synchronize BatchNorm statistics across DDP ranks (LeWM does not)."""
    stop_after_epochs: int | None = None
    """Stop this invocation after this many epochs in total (schedule still spans `epochs`):
    for time-limited jobs, which resume from ckpt/last.ckpt."""
    resume: bool = True
    """Resume from <out>/ckpt/last.ckpt when it exists."""
    progress: bool = True
    """Show the progress bar."""
    logger: str = "tensorboard"
    """Where the curves go besides metrics.jsonl (the record every jepax tool reads, from which
    these are rebuilt on resume): ``tensorboard`` (<run>/tensorboard/, for ``tensorboard
    --logdir runs/``, and <run>/csv/metrics.csv), ``wandb`` (opt-in, needs ``pip install
    wandb``; and the CSV), ``csv``, or ``none``. Tags: train/<term>, val/<term>, lr."""
    loader: str = "windows"
    """Training batches: ``windows`` (each window read on its own, fully shuffled) or
    ``segments`` (contiguous episode segments, every frame inflated once per epoch; batches mix
    ~segment_group_batches x batch / segment_windows segments: ``jepax.data.segments``)."""
    segment_windows: int = 16
    """``loader=segments``: most windows per segment."""
    segment_group_batches: int = 8
    """``loader=segments``: batches cut from one shuffled group of segments."""
    segment_lanes: int = 16
    """``loader=segments``: groups whose batches are interleaved; each frame is inflated once
    per epoch when ``num_workers`` divides it (any value gives the same batches)."""
    window_run: int = 1
    """Training batches of ``batch_size / window_run`` runs of ``window_run`` = k consecutive
    windows of one episode (``loader=windows`` only; ``batch_size`` must be a multiple of k),
    each run's k + H distinct frames carried and ViT-encoded once instead of k x T
    (``jepax.data.runs``; episodes cut into runs of k from their first window, the last run of
    an episode shorter when k does not divide its window count; validation stays per window).
    1: each window drawn on its own, the batches and metrics of a run without this setting.
    A ``snapshot_cooldown`` branch draws its batches in the run's layout: at k > 1 runs of k
    from a run plan of its own seed (``cooldown_batches``). For the same windows k > 1 is the
    same computation as k = 1: the ViT is applied per frame (no dropout, no batch statistics),
    so a frame's features are the same whether computed once or k times,
    and the projector (its BatchNorm), the predictor, SIGReg and every term then run on the
    gathered per-window (B, T) latents as at k = 1: every loss term, prediction and SIGReg
    alike, and every gradient are equal up to float rounding (tested). What differs is the
    windows sampled: a batch holds B/k runs of overlapping, correlated windows, B + H x B/k
    distinct frames (a few more where an episode's shorter last run splits a run at a batch
    boundary; k = 1: B independent windows, up to B x T), so everything that is a
    statistic over the batch (SIGReg's per-row distribution test, the projector's BatchNorm
    statistics) is taken over a more correlated sample, and the trajectory differs. Measured
    at the same step budget (docs/results.md): Visual lost quality at k = 4 and 8 (Two-Room
    control 36 % and 30 % against 70 %), JEPA-x little; compare arms at k = 1."""
    compile: bool = False
    """``torch.compile`` the encoder, the predictor(s) and the physical encoder (in place: the
    state dict, checkpoints and deploy/ keep their names). For GPUs; on a 2-core CPU the
    tiny visual step compiled for 127 s and then ran slower (0.735 vs 0.655 s/step)."""
    compile_backend: str = "inductor"
    """``torch.compile`` backend (``aot_eager`` checks the plumbing without code generation)."""
    optimizer_kernel: str = "auto"
    """AdamW implementation: ``fused`` (one kernel for all parameters), ``foreach``, or
    ``auto`` (fused on CUDA, foreach elsewhere). Same update up to float rounding."""
    optim: OptimConfig = field(default_factory=OptimConfig)
    """Optimizer and schedule."""
    loss: LossConfig = field(default_factory=LossConfig)
    """Loss weights and SIGReg settings."""
    convergence: ConvergenceConfig = field(default_factory=ConvergenceConfig)
    """The rule that decides whether a run has converged (``jepax.curves``)."""
    snapshots: list[float] = field(default_factory=list)
    """Fractions of the budget (each in (0, 1)) at which the deployed model is also written to
    ``snapshots/step-<N>/`` (weights.pt + config.json, deploy/'s layout). Probing a snapshot
    beside the final model is the probe test of convergence (``jepax.curves.probe_settling``;
    ``jepax demo`` and ``jepax sweep`` use [0.4] with ``snapshot_cooldown=0.1``). Never
    changes training."""
    snapshot_cooldown: float = 0.0
    """Length, as a fraction of the budget, of the annealing branch each snapshot gets before it is
    written: a copy of the run (weights, optimizer moments) trains that many more steps with the
    learning rate falling linearly from the run's to zero (``cooldown_branch``; its batches in the
    run's layout, ``window_run``). 0: the snapshot is the run's model at its step, un-annealed.
    Inside a cosine schedule such a model is not the model of a shorter budget (the run's final
    model has had its annealing, the snapshot not), so comparing them measures the annealing; with a
    cooldown the snapshot at 0.4 of the budget plus 0.1 annealed is the model of half the budget,
    and the probe test becomes the budget sweep's doubling test inside one run (``jepax.curves``).
    Never changes the run's own trajectory (tested). Under DDP the branch runs on rank 0 while the
    other ranks wait at their next step."""


@dataclass
class RunConfig:
    """Everything ``jepax train`` reads; ``config.yaml`` in the run dir is this, resolved."""

    arm: str = "visual"
    """visual | jepax | cross_only | share_only | align_only | distill | regress | shuffle |
    fut_abs | fut_delta (see jepax.objectives.ARMS)."""
    seed: int = 0
    """The one seed of the run."""
    out: str | None = None
    """Run directory; default runs/<time>-<arm>-<preset>."""
    data: str | None = None
    """Corpus directory (read by the CLI, which builds the datasets)."""
    preset: str = DEFAULT_PRESET
    """Name of the size preset the config was composed from (smoke | tiny | paper)."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """Model sizes."""
    train: TrainConfig = field(default_factory=TrainConfig)
    """Training settings."""


def register_configs() -> None:
    """Register the structured schema ``jepax_train_schema`` with Hydra's ConfigStore."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="jepax_train_schema", node=RunConfig)


def epoch_budget(overrides: Sequence[str]) -> list[str]:
    """``overrides`` plus ``train.steps=null`` when they set ``train.epochs`` but not
    ``train.steps``: an epoch budget on the command line replaces a preset's step budget (the
    tiny preset's) instead of being silently outranked by it."""
    keys = {o.split("=", 1)[0].lstrip("+~") for o in overrides}
    if "train.epochs" in keys and "train.steps" not in keys:
        return [*overrides, "train.steps=null"]
    return list(overrides)


def compose_config(preset: str = DEFAULT_PRESET, overrides: Sequence[str] = ()) -> DictConfig:
    """Compose the training config from ``conf/jepax_train.yaml`` and a size preset.

    Args:
        preset: smoke | tiny | paper; selects ``model/<preset>`` and ``train/<preset>``
            (a ``preset=<name>`` entry in ``overrides`` wins).
        overrides: Hydra overrides, e.g. ``["arm=jepax", "train.epochs=3"]`` (``train.epochs``
            without ``train.steps`` also sets ``train.steps=null``: an epoch budget).

    Returns:
        The composed, schema-checked config.
    """
    from jepax import conf

    rest = []
    for o in overrides:
        if o.startswith("preset="):
            preset = o.split("=", 1)[1]
        else:
            rest.append(o)
    register_configs()
    presets = conf.expand_presets([f"preset={preset}"], ("model", "train"), field=True)
    return conf.compose("jepax_train", [*presets, *epoch_budget(rest)])


def resolve_config(cfg: RunConfig | DictConfig | dict) -> DictConfig:
    """Merge ``cfg`` onto the schema (checks field names and types) and resolve it."""
    merged = OmegaConf.merge(OmegaConf.structured(RunConfig), cfg)
    OmegaConf.resolve(merged)
    get_arm(merged.arm)  # fail early on a typo
    t = merged.train
    for key, value in (
        ("train.epochs", t.epochs),
        ("train.batch_size", t.batch_size),
        ("train.val_points", t.val_points),
    ):
        if value < 1:
            raise ValueError(f"{key} must be >= 1, got {value}")
    if t.steps is not None and t.steps < 1:
        raise ValueError(f"train.steps must be >= 1 (or null for an epoch budget), got {t.steps}")
    if merged.seed < 0:
        raise ValueError(f"seed must be >= 0, got {merged.seed}")
    check_logger(t.logger)
    if t.loader not in LOADERS:
        raise ValueError(f"train.loader must be one of {', '.join(LOADERS)}, got {t.loader!r}")
    for key in ("segment_windows", "segment_group_batches", "segment_lanes"):
        if t[key] < 1:
            raise ValueError(f"train.{key} must be >= 1, got {t[key]}")
    check_window_run(t)
    optimizer_kernel(t.optimizer_kernel, torch.device("cpu"))  # an unknown name, before any write
    check_snapshot_fractions(t.snapshots)
    check_snapshot_cooldown(t.snapshot_cooldown)
    return merged


def check_window_run(t: DictConfig) -> None:
    """Raise ``ValueError`` (one line) for a ``train.window_run`` the run cannot honour."""
    k = t.window_run
    if k < 1:
        raise ValueError(f"train.window_run must be >= 1, got {k}")
    if k == 1:
        return
    if t.batch_size % k:
        raise ValueError(
            f"train.batch_size={t.batch_size} must be a multiple of train.window_run={k}"
        )
    if t.loader != "windows":
        raise ValueError(f"train.window_run={k} needs train.loader=windows, got {t.loader}")


LOADERS = ("windows", "segments")
"""Values of ``train.loader``."""
OPTIMIZER_KERNELS = ("auto", "fused", "foreach")
"""Values of ``train.optimizer_kernel``."""


def optimizer_kernel(name: str, device: torch.device) -> str:
    """The AdamW flag (``fused`` or ``foreach``) for ``train.optimizer_kernel`` on ``device``."""
    if name not in OPTIMIZER_KERNELS:
        raise ValueError(
            f"train.optimizer_kernel must be one of {', '.join(OPTIMIZER_KERNELS)}, got {name!r}"
        )
    if name == "auto":
        return "fused" if device.type == "cuda" else "foreach"
    return name


LOGGERS = ("tensorboard", "wandb", "csv", "none")
"""Values of ``train.logger``."""


def check_logger(name: str) -> None:
    """Raise ``ValueError`` (one line, what to do) for an unknown ``train.logger`` or one whose
    package is missing; before anything runs."""
    if name not in LOGGERS:
        raise ValueError(f"train.logger must be one of {', '.join(LOGGERS)}, got {name!r}")
    need = {"tensorboard": "tensorboard", "wandb": "wandb"}.get(name)
    if need is not None and importlib.util.find_spec(need) is None:
        hint = "a jepax install has it" if name == "tensorboard" else "optional"
        raise ValueError(
            f"train.logger={name} needs the {need} package (`pip install {need}`; {hint}), "
            "or use train.logger=csv"
        )


@dataclass(frozen=True)
class Derived:
    """A config value a run takes from its inputs rather than from the user's config (the
    action encoder's width from the corpus): kept in the run's resolved record
    (``resolved.yaml``, meta.json ``derived``), never written back into ``config.yaml``."""

    key: str
    """Dotted config key, e.g. ``model.action_dim``."""
    value: Any
    """The value the run is built with."""
    source: str
    """Where the value comes from, in words."""


def apply_derived(cfg: DictConfig, derived: Sequence[Derived] = ()) -> DictConfig:
    """A copy of `cfg` with every derived value set (`cfg` itself is not modified)."""
    out = copy.deepcopy(cfg)
    for d in derived:
        OmegaConf.update(out, d.key, d.value, merge=False)
    return out


def training_identity(cfg: DictConfig) -> dict:
    """What makes a run this run: arm, seed, model sizes and every train setting that changes
    the trajectory (budget, batch, precision, optimiser, loss), as a plain dict."""
    c = OmegaConf.to_container(cfg, resolve=True)
    train_keys = {k: v for k, v in c["train"].items() if k not in HARDWARE_KEYS}
    return {"arm": c["arm"], "seed": c["seed"], "model": c["model"], "train": train_keys}
