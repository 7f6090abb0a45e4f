"""The one place that turns a window batch into the named loss terms of every arm.

An arm is a row of ``ARMS``: which loss terms it sums, whether it has a physical branch, whether
the physical histories go through the shared predictor or a second one, and which auxiliary head
it trains. The training loop is the same for all arms (dreamerv3-style): ``compute_terms`` returns
a dict of named scalar terms, ``loss_weights`` a dict of weights with exactly the same keys, and
``combine`` asserts the key sets match, checks every term is finite and sums them. An ablation is
a different row of the table, never a different loop.

Notation (paper Sections 3-4): z^o = f(o) visual latents, z^s = h(s) physical latents, both
(B, T, D) over the T = H + 1 window rows; Z^m = z^m[:, :H] the histories; a the (B, H, A) action
chunks; p^m = g(Z^m, a) the teacher-forced predictions, (B, H, D), row i predicting z[:, i + 1].

| arm        | terms                                              | predictors | phys | head    |
|------------|----------------------------------------------------|------------|------|---------|
| visual     | pred_o2o, sigreg_o                                 | one        | no   | -       |
| jepax      | pred_o2o, pred_o2s, pred_s2o, pred_s2s, sigreg_o/s | shared     | yes  | -       |
| cross_only | the four pred terms, sigreg_o/s                    | separate   | yes  | -       |
| share_only | pred_o2o, pred_s2s, sigreg_o/s                     | shared     | yes  | -       |
| align_only | pred_o2o, pred_s2s, align, sigreg_o/s              | shared     | yes  | -       |
| distill    | pred_o2o, pred_s2s, distill, sigreg_o/s            | separate   | yes  | -       |
| regress    | pred_o2o, sigreg_o, regress                        | one        | no   | regress |
| shuffle    | as jepax (partner pairing done by the dataset)     | shared     | yes  | -       |
| fut_abs    | pred_o2o, sigreg_o, fut_abs                        | one        | no   | fut     |
| fut_delta  | pred_o2o, sigreg_o, fut_delta                      | one        | no   | fut     |

``shuffle`` is the jepax objective verbatim: its mispairing (privileged stream from a fixed
partner episode) is done by the dataset (``WindowDataset(..., partner=...)`` swaps the
``PRIVILEGED_KEYS``), so ``ArmSpec.partner`` tells the data side to do it and nothing here
changes.

Squared errors are means over batch, rows and latent dimensions, as in LeWM's
``(pred - tgt).pow(2).mean()`` (the paper writes ||.||^2; the mean only rescales all prediction
terms by 1/D and keeps LeWM's balance against beta = 0.09). The parallelogram identity of
Equation 3 holds for the means exactly as for the sums.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Literal

import torch
from einops import rearrange
from torch import nn

from jepax.data.batch import RUN_KEYS, WINDOW_KEYS
from jepax.models.config import ModelConfig, as_model_config
from jepax.models.heads import MLPHead
from jepax.models.physical import PhysicalEncoder
from jepax.models.predictor import ARPredictor
from jepax.models.projector import MLPProjector
from jepax.models.sigreg import SIGReg
from jepax.models.world_model import VisualWorldModel, apply_dynamics
from jepax.state.schema import EE_TOKEN_DIM, NUM_SLOTS, OBJ_TOKEN_DIM, POSE_TARGET_DIM


@dataclass
class LossConfig:
    """Weights and SIGReg settings of the objective (paper Appendix G, H)."""

    pred: float = 1.0
    """Weight of every source-target prediction term (paper: all equal)."""
    beta: float = 0.09
    """SIGReg weight, applied to each branch separately (paper: 0.09)."""
    sigreg_knots: int = 17
    """Integration knots of the Epps-Pulley statistic on [0, sigreg_t_max] (paper: 17)."""
    sigreg_t_max: float = 3.0
    """Upper end of the Epps-Pulley integration range (LeJEPA: 3)."""
    sigreg_num_proj: int = 1024
    """Random unit projections per SIGReg call (paper: 1024)."""
    align: float = 1.0
    """lambda_align of Align-only, ||z^o - z^s||^2 over the whole window (paper: 1)."""
    distill: float = 1.0
    """Weight of Distill's ||z^o - sg(z^s)||^2 (the paper gives none; 1)."""
    regress: float = 1.0
    """Weight of Regress's masked state-regression term (paper: 1)."""
    fut: float = 1.0
    """Weight of the Fut-abs / Fut-delta head term (as Regress: 1)."""


@dataclass(frozen=True)
class ArmSpec:
    """One arm: its loss terms and wiring (see the module table)."""

    name: str
    terms: tuple[str, ...]
    """Names of the loss terms, in the order they are computed (and SIGReg is called)."""
    predictors: Literal["shared", "separate"] = "shared"
    """"shared": physical histories use the visual predictor and pred_proj; "separate": a
    second predictor + pred_proj of the same size advances them."""
    physical: bool = False
    """Whether the arm has a physical encoder."""
    head: Literal["none", "regress", "fut"] = "none"
    """Auxiliary MLP head: none, z^o_t -> s_t (Regress) or (z^o_t, a_t) -> s_{t+1} (Fut-*)."""
    partner: bool = False
    """Whether the dataset must read the privileged stream from the partner episode."""
    summary: str = ""


_FOUR = ("pred_o2o", "pred_o2s", "pred_s2o", "pred_s2s")
_SIG2 = ("sigreg_o", "sigreg_s")

ARMS: dict[str, ArmSpec] = {
    spec.name: spec
    for spec in (
        ArmSpec("visual", ("pred_o2o", "sigreg_o"), summary="LeWM: self-prediction + SIGReg"),
        ArmSpec("jepax", _FOUR + _SIG2, physical=True, summary="Eq. 2: 4 terms, shared g"),
        ArmSpec(
            "cross_only",
            _FOUR + _SIG2,
            predictors="separate",
            physical=True,
            summary="the four terms, separate visual and physical predictors",
        ),
        ArmSpec(
            "share_only",
            ("pred_o2o", "pred_s2s") + _SIG2,
            physical=True,
            summary="shared predictor, within-modality terms only",
        ),
        ArmSpec(
            "align_only",
            ("pred_o2o", "pred_s2s", "align") + _SIG2,
            physical=True,
            summary="shared predictor, within-modality terms + lambda ||z^o - z^s||^2",
        ),
        ArmSpec(
            "distill",
            ("pred_o2o", "pred_s2s", "distill") + _SIG2,
            predictors="separate",
            physical=True,
            summary="separate predictors, within-modality terms + ||z^o - sg(z^s)||^2",
        ),
        ArmSpec(
            "regress",
            ("pred_o2o", "sigreg_o", "regress"),
            head="regress",
            summary="visual + per-frame pose regression head z^o_t -> s_t",
        ),
        ArmSpec(
            "shuffle",
            _FOUR + _SIG2,
            physical=True,
            partner=True,
            summary="jepax on a fixed derangement of the privileged episodes (dataset side)",
        ),
        ArmSpec(
            "fut_abs",
            ("pred_o2o", "sigreg_o", "fut_abs"),
            head="fut",
            summary="visual + head (z^o_t, a_t) -> s_{t+1}",
        ),
        ArmSpec(
            "fut_delta",
            ("pred_o2o", "sigreg_o", "fut_delta"),
            head="fut",
            summary="visual + head (z^o_t, a_t) -> s_{t+1} - s_t",
        ),
    )
}

_WEIGHT_FIELD = {
    "pred_o2o": "pred",
    "pred_o2s": "pred",
    "pred_s2o": "pred",
    "pred_s2s": "pred",
    "sigreg_o": "beta",
    "sigreg_s": "beta",
    "align": "align",
    "distill": "distill",
    "regress": "regress",
    "fut_abs": "fut",
    "fut_delta": "fut",
}
"""Which LossConfig field weighs each term."""


def get_arm(name: str) -> ArmSpec:
    """The spec of arm ``name``, with a clear error for unknown names."""
    if name not in ARMS:
        raise ValueError(f"unknown arm={name!r}; expected one of {', '.join(ARMS)}")
    return ARMS[name]


def loss_weights(arm: ArmSpec | str, cfg: LossConfig) -> dict[str, float]:
    """The weight of every term of ``arm`` (same keys as ``compute_terms`` returns)."""
    spec = get_arm(arm) if isinstance(arm, str) else arm
    return {t: float(getattr(cfg, _WEIGHT_FIELD[t])) for t in spec.terms}


class NonFiniteLossError(FloatingPointError):
    """A loss term became NaN or inf; the message names the term(s)."""


# ------------------------------------------------------------------------------------ system


class TrainingSystem(nn.Module):
    """Every trainable module of one arm; ``deployed()`` is the part that ships.

    Args:
        model_cfg: model sizes.
        loss_cfg: SIGReg settings.
        arm: arm name or spec.
        seed: seed of the SIGReg directions (the run seed).

    Attributes:
        wm: the deployed ``VisualWorldModel`` (encoder, projector, action encoder, predictor,
            pred_proj), identical in every arm.
        physical: ``PhysicalEncoder`` or None.
        phys_predictor, phys_pred_proj: the second predictor of "separate" arms, or None.
        head: the Regress / Fut-* ``MLPHead`` or None.
        sigreg: the SIGReg module (holds only a call counter).
    """

    def __init__(
        self,
        model_cfg: ModelConfig,
        loss_cfg: LossConfig,
        arm: ArmSpec | str,
        seed: int = 0,
    ) -> None:
        super().__init__()
        cfg = as_model_config(model_cfg)
        self.arm = get_arm(arm) if isinstance(arm, str) else arm
        D, A = cfg.embed_dim, cfg.action_dim
        self.wm = VisualWorldModel(cfg)
        self.sigreg = SIGReg(
            loss_cfg.sigreg_knots, loss_cfg.sigreg_num_proj, loss_cfg.sigreg_t_max, seed=seed
        )
        self.physical = PhysicalEncoder(D, cfg.physical) if self.arm.physical else None
        separate = self.arm.physical and self.arm.predictors == "separate"
        self.phys_predictor = ARPredictor(cfg.history, D, cfg.predictor) if separate else None
        self.phys_pred_proj = MLPProjector(D, cfg.projector_hidden, D) if separate else None
        head_in = {"none": 0, "regress": D, "fut": D + A}[self.arm.head]
        self.head = MLPHead(head_in, cfg.head.hidden, POSE_TARGET_DIM) if head_in else None

    def deployed(self) -> VisualWorldModel:
        """The visual-only world model that ships (same parameter count in every arm)."""
        return self.wm


# ------------------------------------------------------------------------------------- terms


def check_batch(batch: Mapping[str, torch.Tensor], history: int) -> tuple[int, int]:
    """Validate the window batch layout of ``jepax.data.batch`` (or its run layout); return
    (B, H).

    Raises:
        KeyError / ValueError naming the field and the expected layout.
    """
    runs = "frame_index" in batch  # the run layout: frames + frame_index instead of pixels
    keys = [k for k in WINDOW_KEYS if k != "pixels"] + list(RUN_KEYS) if runs else WINDOW_KEYS
    missing = [k for k in keys if k not in batch]
    if missing:
        raise KeyError(f"window batch lacks {missing}; expected keys {list(keys)}")
    if runs:
        fr, idx = batch["frames"], batch["frame_index"]
        if fr.ndim != 4 or fr.dtype != torch.uint8 or fr.shape[-1] != 3:
            raise ValueError(
                f"batch['frames'] must be uint8 (F, S, S, 3), got {fr.dtype} {tuple(fr.shape)}"
            )
        if idx.ndim != 2 or idx.dtype != torch.int64:
            raise ValueError(
                f"batch['frame_index'] must be int64 (B, T), got {idx.dtype} {tuple(idx.shape)}"
            )
        B, T = idx.shape
    else:
        px = batch["pixels"]
        if px.ndim != 5 or px.dtype != torch.uint8 or px.shape[-1] != 3:
            raise ValueError(
                f"batch['pixels'] must be uint8 (B, T, S, S, 3), got {px.dtype} {tuple(px.shape)}"
            )
        B, T = px.shape[:2]
    H = T - 1
    if not 1 <= H <= history:
        raise ValueError(f"window has T={T} rows, i.e. H={H}; the model takes 1 <= H <= {history}")
    expect = {
        "action": (B, H, None),
        "obj_tokens": (B, T, NUM_SLOTS, OBJ_TOKEN_DIM),
        "ee_token": (B, T, EE_TOKEN_DIM),
        "slot_mask": (B, NUM_SLOTS),
        "pose_target": (B, T, POSE_TARGET_DIM),
        "pose_mask": (B, POSE_TARGET_DIM),
    }
    for key, shape in expect.items():
        got = tuple(batch[key].shape)
        if len(got) != len(shape) or any(
            s is not None and s != g for s, g in zip(shape, got, strict=True)
        ):
            raise ValueError(f"batch[{key!r}] has shape {got}, expected {shape} (B={B}, T={T})")
    for key in ("slot_mask", "pose_mask"):
        if batch[key].dtype != torch.bool:
            raise ValueError(f"batch[{key!r}] must be bool, got {batch[key].dtype}")
    return B, H


def _mse(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a.float() - b.float()).square().mean()


def _masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """sum_d m_d (pred - target)^2 / sum_d m_d over (B, T, 85), mask (B, 85) broadcast over T."""
    m = mask.unsqueeze(1).expand_as(pred).float()
    return ((pred.float() - target.float()).square() * m).sum() / m.sum().clamp_min(1.0)


def _pred_term(src: str, tgt: str) -> Callable:
    def term(lat: dict, batch: Mapping, system: TrainingSystem) -> torch.Tensor:
        return _mse(lat[f"p_{src}"], lat[f"z_{tgt}"][:, 1:])

    return term


def _sigreg_term(branch: str) -> Callable:
    def term(lat: dict, batch: Mapping, system: TrainingSystem) -> torch.Tensor:
        return system.sigreg(rearrange(lat[f"z_{branch}"], "b t d -> t b d"))

    return term


def _align(lat: dict, batch: Mapping, system: TrainingSystem) -> torch.Tensor:
    # Align-only: whole encoded window, neither side detached.
    return _mse(lat["z_o"], lat["z_s"])


def _distill(lat: dict, batch: Mapping, system: TrainingSystem) -> torch.Tensor:
    # Distill: raw encoder outputs on both sides (no pred_proj, no head), physical side frozen.
    return _mse(lat["z_o"], lat["z_s"].detach())


def _regress(lat: dict, batch: Mapping, system: TrainingSystem) -> torch.Tensor:
    return _masked_mse(system.head(lat["z_o"]), batch["pose_target"], batch["pose_mask"])


def _fut(delta: bool) -> Callable:
    def term(lat: dict, batch: Mapping, system: TrainingSystem) -> torch.Tensor:
        H = batch["action"].shape[1]
        s = batch["pose_target"]
        target = s[:, 1:] - s[:, :H] if delta else s[:, 1:]
        x = torch.cat([lat["z_o"][:, :H], batch["action"].to(lat["z_o"].dtype)], dim=-1)
        return _masked_mse(system.head(x), target, batch["pose_mask"])

    return term


TERMS: dict[str, Callable] = {
    "pred_o2o": _pred_term("o", "o"),
    "pred_o2s": _pred_term("o", "s"),
    "pred_s2o": _pred_term("s", "o"),
    "pred_s2s": _pred_term("s", "s"),
    "sigreg_o": _sigreg_term("o"),
    "sigreg_s": _sigreg_term("s"),
    "align": _align,
    "distill": _distill,
    "regress": _regress,
    "fut_abs": _fut(delta=False),
    "fut_delta": _fut(delta=True),
}
"""Term name -> fn(latents, batch, system) -> scalar."""
assert set(TERMS) == set(_WEIGHT_FIELD)


def encode_window(
    system: TrainingSystem, batch: Mapping[str, torch.Tensor]
) -> dict[str, torch.Tensor]:
    """Compute the latents and predictions the arm's terms need.

    A batch in the run layout (``frames`` + ``frame_index``, ``train.window_run`` > 1) has its
    distinct frames encoded once by the ViT and each window's features gathered from them
    (``VisualWorldModel.encode_gathered``); everything after that is per window, as for the
    window layout, so the latents and every term equal those of the gathered window batch.

    Returns:
        dict with "z_o" (B, T, D), "p_o" (B, H, D) and, for arms with a physical branch,
        "z_s" (B, T, D) and (when a term needs it) "p_s" (B, H, D).
    """
    spec = system.arm
    wm = system.wm
    _, H = check_batch(batch, wm.history)
    if "frame_index" in batch:  # run layout: the ViT encodes each distinct frame once
        z_o = wm.encode_gathered(batch["frames"], batch["frame_index"])
    else:
        z_o = wm.encode(batch["pixels"])
    act_emb = wm.embed_actions(batch["action"])
    lat = {"z_o": z_o, "p_o": apply_dynamics(wm.predictor, wm.pred_proj, z_o[:, :H], act_emb)}
    if spec.physical:
        z_s = system.physical(batch["obj_tokens"], batch["ee_token"], batch["slot_mask"])
        lat["z_s"] = z_s
        if any(t.startswith("pred_s2") for t in spec.terms):
            if spec.predictors == "shared":
                pred, proj = wm.predictor, wm.pred_proj
            else:
                pred, proj = system.phys_predictor, system.phys_pred_proj
            lat["p_s"] = apply_dynamics(pred, proj, z_s[:, :H], act_emb)
    return lat


def compute_terms(
    system: TrainingSystem,
    batch: Mapping[str, torch.Tensor],
    return_latents: bool = False,
) -> dict[str, torch.Tensor] | tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """The named loss terms of ``system.arm`` on one window batch.

    Args:
        system: the arm's modules.
        batch: a window batch (``jepax.data.batch`` layout).
        return_latents: also return the latents of ``encode_window`` (for tests and probes).

    Returns:
        {term name: scalar tensor}, keys exactly ``system.arm.terms`` (and the latents).
    """
    lat = encode_window(system, batch)
    terms = {name: TERMS[name](lat, batch, system) for name in system.arm.terms}
    return (terms, lat) if return_latents else terms


def combine(
    terms: Mapping[str, torch.Tensor],
    weights: Mapping[str, float],
    where: str = "",
    check_finite: bool = True,
) -> torch.Tensor:
    """sum_k weights[k] * terms[k], after checking the key sets match and every term is finite.

    Args:
        terms: named scalar terms.
        weights: the weight of every term (same keys).
        where: context for error messages (e.g. "arm=jepax step=12").
        check_finite: False skips the finiteness check (one host sync): for a caller that
            checks the values itself later without blocking (``jepax.train.MetricsLog``).

    Raises:
        KeyError: the key sets differ.
        NonFiniteLossError: a term is NaN or inf (named in the message).
    """
    if set(terms) != set(weights):
        raise KeyError(
            f"loss terms {sorted(terms)} and weights {sorted(weights)} differ "
            f"(missing weights: {sorted(set(terms) - set(weights))}, "
            f"weights without a term: {sorted(set(weights) - set(terms))})"
        )
    names = list(terms)
    if check_finite:
        values = torch.stack([terms[k].float() for k in names])
        if not bool(torch.isfinite(values).all()):  # one host sync for all terms
            raise nonfinite_error(
                dict(zip(names, values.detach().cpu().tolist(), strict=True)), where
            )
    return sum(weights[k] * terms[k] for k in names)


def nonfinite_error(values: Mapping[str, float], where: str = "") -> NonFiniteLossError:
    """The error for loss terms of which some are NaN or inf (``values``: every term's value)."""
    bad = {k: v for k, v in values.items() if not math.isfinite(v)}
    return NonFiniteLossError(
        f"non-finite loss term(s) {bad}"
        + (f" at {where}" if where else "")
        + "; stopping. Check the inputs of these terms (corpus normalization, NaN in the "
        "batch) and the learning rate."
    )


def count_parameters(module: nn.Module) -> int:
    """Number of parameters (trainable or not) of a module."""
    return sum(p.numel() for p in module.parameters())
