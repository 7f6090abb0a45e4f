"""The deployed visual-only world model (LeWM's ``JEPA``): what every arm ships.

It holds exactly LeWM's five parts, under LeWM's attribute names so that state dicts line up:

    encoder         HF ViTModel, read out at the CLS token          (f_theta, with projector)
    projector       BatchNorm MLP, CLS -> z^o                       (D)
    action_encoder  Embedder, action chunk -> action embedding      (A -> D)
    predictor       ARPredictor, causal AdaLN-zero transformer      (g_psi, with pred_proj)
    pred_proj       BatchNorm MLP, predictor output -> predicted z  (D)

and implements the world-model protocol the planners and probes use (shape letters: B batch,
S candidate samples, T time, H history, N rollout steps, D latent, A action chunk = 25):

    encode(pixels)              uint8 (B, T, S_px, S_px, 3) -> z (B, T, D)
    predict(z_hist, a_hist)     (B, T, D), (B, T, A) -> z_next (B, D)
    rollout(z0_hist, actions)   (..., H0, D), (..., H0 - 1 + N, A) -> z_traj (..., N, D)

The physical branch, the auxiliary heads and any second predictor live in the training system
(``jepax.objectives``) and never reach this module.
"""

from __future__ import annotations

import torch
from einops import rearrange
from torch import nn

from jepax.models.action_encoder import ActionEncoder
from jepax.models.config import ModelConfig, as_model_config
from jepax.models.predictor import ARPredictor
from jepax.models.projector import MLPProjector
from jepax.models.vit import PixelNormalizer, build_vit, encode_cls


def apply_dynamics(
    predictor: ARPredictor, pred_proj: MLPProjector, z: torch.Tensor, act_emb: torch.Tensor
) -> torch.Tensor:
    """Teacher-forced prediction g(z, a) = pred_proj(predictor(z, a)) (LeWM's ``JEPA.predict``).

    Args:
        predictor: the transformer.
        pred_proj: its output projection.
        z: (B, T, D) latent history, T <= H.
        act_emb: (B, T, D) action embeddings of the same rows.

    Returns:
        (B, T, D); row i predicts latent i + 1.
    """
    B = z.shape[0]
    h = predictor(z, act_emb)
    return rearrange(pred_proj(rearrange(h, "b t d -> (b t) d")), "(b t) d -> b t d", b=B)


class VisualWorldModel(nn.Module):
    """LeWM: ViT + projector + action encoder + AdaLN-zero predictor + output projection.

    Args:
        cfg: model sizes (only the visual, predictor, action and projector fields are read).

    Weight initialization lives in each part (see ``build_vit``, ``MLPProjector``,
    ``ActionEncoder``, ``ARPredictor.reset_parameters``).
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        cfg = as_model_config(cfg)
        self.cfg = cfg
        self.embed_dim = cfg.embed_dim
        self.history = cfg.history
        self.action_dim = cfg.action_dim
        self.normalize = PixelNormalizer()
        self.encoder = build_vit(cfg.vision)
        self.projector = MLPProjector(cfg.vision.hidden_size, cfg.projector_hidden, cfg.embed_dim)
        self.action_encoder = ActionEncoder(
            cfg.action_dim,
            cfg.embed_dim,
            cfg.action_encoder.smoothed_dim,
            cfg.action_encoder.mlp_scale,
        )
        self.predictor = ARPredictor(cfg.history, cfg.embed_dim, cfg.predictor)
        self.pred_proj = MLPProjector(cfg.embed_dim, cfg.projector_hidden, cfg.embed_dim)

    # ----------------------------------------------------------------------------- protocol

    def encode(self, pixels: torch.Tensor) -> torch.Tensor:
        """Encode frames to latents z^o.

        Args:
            pixels: uint8 (B, T, S_px, S_px, 3) RGB frames (any device; normalized here).

        Returns:
            (B, T, D) latents.
        """
        assert pixels.ndim == 5 and pixels.shape[-1] == 3, (
            f"pixels must be uint8 (B, T, S, S, 3), got {pixels.dtype} {tuple(pixels.shape)}"
        )
        B = pixels.shape[0]
        images = self.normalize(rearrange(pixels, "b t h w c -> (b t) h w c"))
        z = self.projector(encode_cls(self.encoder, images))
        return rearrange(z, "(b t) d -> b t d", b=B)

    def encode_gathered(self, frames: torch.Tensor, frame_index: torch.Tensor) -> torch.Tensor:
        """Encode windows whose frames are shared (the run layout of ``jepax.data.batch``).

        The ViT runs once per distinct frame; each window's CLS features are gathered from
        those, and the projector (its BatchNorm included) runs on the gathered (B x T) rows,
        so the result equals ``encode(frames[frame_index])`` (the ViT is per frame and has no
        batch statistics) at F instead of B x T frames of ViT work.

        Args:
            frames: uint8 (F, S_px, S_px, 3) distinct RGB frames.
            frame_index: int64 (B, T); ``frames[frame_index[b, t]]`` is row t of window b.

        Returns:
            (B, T, D) latents.
        """
        assert frames.ndim == 4 and frames.shape[-1] == 3 and frame_index.ndim == 2, (
            f"frames must be uint8 (F, S, S, 3) and frame_index (B, T), got "
            f"{tuple(frames.shape)} and {tuple(frame_index.shape)}"
        )
        B = frame_index.shape[0]
        cls = encode_cls(self.encoder, self.normalize(frames))  # (F, hidden)
        z = self.projector(cls[frame_index.reshape(-1)])
        return rearrange(z, "(b t) d -> b t d", b=B)

    def embed_actions(self, action: torch.Tensor) -> torch.Tensor:
        """(B, T, A) action chunks -> (B, T, D) action embeddings."""
        return self.action_encoder(action)

    def predict_sequence(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Teacher-forced predictions over a history (what training supervises).

        Args:
            z: (B, T, D) latents, T <= H.
            action: (B, T, A) the action chunk applied at each row.

        Returns:
            (B, T, D); row i predicts latent i + 1.
        """
        assert z.shape[:2] == action.shape[:2], (
            f"latents {tuple(z.shape)} and actions {tuple(action.shape)} must share (B, T)"
        )
        return apply_dynamics(self.predictor, self.pred_proj, z, self.embed_actions(action))

    def predict(self, z_hist: torch.Tensor, a_hist: torch.Tensor) -> torch.Tensor:
        """Predict the latent after the last history row.

        Args:
            z_hist: (B, T, D) latent history, any T >= 1 (only the last H rows are used).
            a_hist: (B, T, A) actions; a_hist[:, i] is applied at row i, so a_hist[:, -1] is
                the action taken at the last observed row.

        Returns:
            (B, D) the predicted next latent.
        """
        H = self.history
        return self.predict_sequence(z_hist[:, -H:], a_hist[:, -H:])[:, -1]

    def rollout(self, z0_hist: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Roll the latent dynamics forward autoregressively (LeWM's rollout convention).

        Args:
            z0_hist: (..., H0, D) observed latents, any leading dims (e.g. (B, S) candidates).
            actions: (..., H0 - 1 + N, A) with the same leading dims (or broadcastable to
                them): actions[..., :H0 - 1] are the actions already taken between the observed
                rows and actions[..., H0 - 1 + i] is applied at the i-th row to predict. With a
                single observed frame (H0 = 1) ``actions`` is just the N planned chunks.

        Returns:
            (..., N, D) predicted latents, one per planned action; the model's own predictions
            are fed back as history (truncated to the last H rows).
        """
        lead = torch.broadcast_shapes(z0_hist.shape[:-2], actions.shape[:-2])
        H0, D = z0_hist.shape[-2:]
        n_act, A = actions.shape[-2:]
        N = n_act - (H0 - 1)
        assert D == self.embed_dim and A == self.action_dim and N >= 1, (
            f"rollout needs z0_hist (..., H0, {self.embed_dim}) and actions "
            f"(..., H0 - 1 + N, {self.action_dim}) with N >= 1; got {tuple(z0_hist.shape)} "
            f"and {tuple(actions.shape)}"
        )
        z = z0_hist.expand(*lead, H0, D).reshape(-1, H0, D)
        a = actions.expand(*lead, n_act, A).reshape(-1, n_act, A)
        act_emb = self.embed_actions(a)  # embed once: the embedder is row-wise
        H = self.history
        preds = []
        for i in range(N):
            rows = H0 + i  # latents available so far
            z_in = z[:, -H:]
            e_in = act_emb[:, max(0, rows - H) : rows]
            nxt = apply_dynamics(self.predictor, self.pred_proj, z_in, e_in)[:, -1:]
            preds.append(nxt)
            z = torch.cat([z, nxt], dim=1)
        out = torch.cat(preds, dim=1)
        return out.reshape(*lead, N, D)
