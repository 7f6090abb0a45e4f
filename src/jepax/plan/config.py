"""Structured configs of the planners and of the action prior (Hydra dataclasses).

The defaults here are the paper's settings (Section 4 "Deployment", Appendix G "Planning"), which
are LeWM's CEM settings; the YAML files only select a solver or override sizes:

    conf/planner/{cem,zcem,random}.yaml   the solver (``planner=cem``)
    conf/search/{smoke,tiny,paper}.yaml   the search budget, at ``planner.search`` (a preset)
    conf/action_prior.yaml                ``jepax train-action-prior``
    conf/prior/{smoke,tiny,paper}.yaml    its training budget, at ``prior`` (a preset)
"""

from __future__ import annotations

from dataclasses import dataclass, field

from jepax.conf import DEFAULT_PRESET
from jepax.data.batch import ACTION_DIM, CHUNK

PLANNERS = ("cem", "zcem", "random")
SELECT = ("best", "mean")
DYNAMICS = ("model", "sim")
COSTS = ("latent", "state", "pixels")


@dataclass
class SearchConfig:
    """The CEM budget, shared by action-space CEM and z-CEM (unused by ``random``)."""

    samples: int = 300
    """S: candidates evaluated per iteration, the current mean included (paper, LeWM: 300)."""
    iterations: int = 30
    """CEM refinement iterations (paper, LeWM: 30)."""
    elites: int = 30
    """Lowest-cost candidates the distribution is refit to each iteration (paper: 30 = 10%)."""
    init_std: float = 1.0
    """Initial standard deviation of the search distribution around a zero mean (paper: 1)."""
    select: str = "best"
    """Which plan is returned: ``best``, the lowest-cost candidate evaluated in any iteration,
    or ``mean``, the final refit mean (what LeWM's released CEM solver returns; it is never
    itself evaluated)."""
    clip: bool = True
    """Action-space CEM: clip candidates to [-1, 1] before they are evaluated and refit (the
    plan then is feasible as searched). False is stable-worldmodel 0.1.1's ``CEMSolver``:
    candidates are evaluated unclipped, and LeWM's single-task harness executes the returned
    actions unclipped as swm's ``World`` does (``planner=cem_lewm`` sets this and
    ``select=mean``; `jepax.eval.control.mpc.executes_clipped`)."""


@dataclass
class PlannerConfig:
    """One planner: the solver, the plan's shape, its seed, its search budget."""

    name: str = "cem"
    """cem (action-space CEM) | zcem (CEM over the action-VAE latent) | random (reference)."""
    horizon: int = 5
    """T: macro-steps (model rows) per plan (paper: 5)."""
    action_block: int = CHUNK
    """Environment actions per macro-step (LeWM's ``action_block``; the corpus chunk, 5): one
    planned row is a chunk of action_block x action_dim values (25 on the tabletop suite)."""
    action_dim: int = ACTION_DIM
    """Width of one env action: 5 on the tabletop suite; 2 for Push-T, Two-Room and Reacher,
    5 for Cube (`jepax control` sets it from the corpus). A planned row is action_block x
    action_dim values."""
    receding_horizon: int = 5
    """Macro-steps the MPC loop executes open loop before replanning (paper: all 5, i.e. 25 env
    actions). When smaller than ``horizon`` the unexecuted tail warm-starts the next plan's mean
    (``Planner.plan(..., warm_start=...)``)."""
    seed: int = 0
    """Seed of the planner's own ``torch.Generator``; successive plans continue its stream."""
    bf16: bool = True
    """Roll out under bf16 autocast when the latents live on CUDA (never on CPU)."""
    search: SearchConfig = field(default_factory=SearchConfig)
    """The CEM budget (cem and zcem)."""
    prior: str | None = None
    """Action-prior directory written by ``jepax train-action-prior`` (zcem only, required)."""
    dynamics: str = "model"
    """What scores a candidate's future: model (the world model's latent rollout, what the
    paper plans with) | sim (a ceiling rung: the candidate is executed in a copy of the
    simulator restored to the scenario's current state; tabletop suite only)."""
    cost: str = "latent"
    """Terminal cost: latent (squared L2 of the terminal latent to the goal frame's, Eq. 4; with
    dynamics=sim the rendered terminal frame is encoded by the run's encoder, LeWM's cost) |
    state (weighted distance of the privileged state to the goal row's,
    `jepax.eval.control.sim_rollout.state_cost`) | pixels (raw-pixel squared L2 of the rendered
    terminal frame to the goal frame). state and pixels need dynamics=sim."""


@dataclass
class ActionPriorConfig:
    """The action VAE of Appendix G and its training budget."""

    latent_dim: int = 32
    """L: VAE latent width (paper: 32)."""
    hidden: int = 512
    """Width of the two hidden layers of the encoder and of the decoder MLPs (paper: 512)."""
    macro_steps: int = 5
    """Corpus rows per training chunk: 5 rows x 25 = 125 inputs (paper: 5)."""
    beta: float = 0.1
    """Weight of the KL term (paper: 0.1)."""
    steps: int = 20_000
    """Optimizer steps (paper: 20,000)."""
    batch_size: int = 256
    """Chunks per step, drawn uniformly with replacement (the paper does not state it)."""
    lr: float = 1e-3
    """AdamW peak learning rate, cosine-decayed to ``lr * min_lr_frac`` (paper: 1e-3)."""
    min_lr_frac: float = 0.0
    """Final learning rate as a fraction of ``lr``."""
    weight_decay: float = 1e-5
    """AdamW weight decay (paper: 1e-5)."""
    log_every: int = 100
    """Steps between rows of metrics.jsonl."""


@dataclass
class ActionPriorRunConfig:
    """``jepax train-action-prior data=<corpus> out=<dir> [preset=...] [prior.steps=...]``."""

    preset: str = DEFAULT_PRESET
    """smoke | tiny | paper: selects conf/prior/<preset>.yaml (sizes only)."""
    data: str | None = None
    """Corpus directory (with manifest.json); chunks come from its training split only."""
    out: str | None = None
    """Output directory; the prior is written to <out>/action_prior/ (default: a new
    directory under runs/)."""
    seed: int = 0
    """Seed of the initialization, the minibatch draws and the reparameterization noise."""
    prior: ActionPriorConfig = field(default_factory=ActionPriorConfig)
    """The VAE and its training budget."""


def register_configs() -> None:
    """Register the schemas: ``action_prior_schema`` and ``planner/schema``."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="action_prior_schema", node=ActionPriorRunConfig)
    cs.store(group="planner", name="schema", node=PlannerConfig)


def check_planner_config(cfg: PlannerConfig) -> None:
    """Raise ``ValueError`` naming the field when a planner config is inconsistent."""
    if cfg.name not in PLANNERS:
        raise ValueError(f"planner.name must be one of {PLANNERS}, got {cfg.name!r}")
    if cfg.horizon < 1 or cfg.action_block < 1:
        raise ValueError(
            f"planner.horizon and planner.action_block must be >= 1, got {cfg.horizon}, "
            f"{cfg.action_block}"
        )
    if not 1 <= cfg.receding_horizon <= cfg.horizon:
        raise ValueError(
            f"planner.receding_horizon must be in [1, horizon={cfg.horizon}], got "
            f"{cfg.receding_horizon}"
        )
    if cfg.dynamics not in DYNAMICS:
        raise ValueError(f"planner.dynamics must be one of {DYNAMICS}, got {cfg.dynamics!r}")
    if cfg.cost not in COSTS:
        raise ValueError(f"planner.cost must be one of {COSTS}, got {cfg.cost!r}")
    if cfg.dynamics == "model" and cfg.cost != "latent":
        raise ValueError(
            f"planner.cost={cfg.cost} needs planner.dynamics=sim: a world model predicts latents, "
            "not states or pixels"
        )
    s = cfg.search
    if cfg.name != "random":
        if s.samples < 2 or not 1 <= s.elites <= s.samples or s.iterations < 1:
            raise ValueError(
                "planner.search needs samples >= 2, 1 <= elites <= samples and iterations >= 1; "
                f"got samples={s.samples}, elites={s.elites}, iterations={s.iterations}"
            )
        if s.elites < 2:
            raise ValueError(
                f"planner.search.elites must be >= 2 to refit a standard deviation, got {s.elites}"
            )
        if s.init_std <= 0:
            raise ValueError(f"planner.search.init_std must be > 0, got {s.init_std}")
        if s.select not in SELECT:
            raise ValueError(f"planner.search.select must be one of {SELECT}, got {s.select!r}")
