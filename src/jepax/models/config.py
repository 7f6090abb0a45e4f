"""Structured configs of the models (Hydra dataclasses).

The defaults here are the paper's sizes (Appendix G, "Encoders" and "Predictor and objective");
the presets in ``jepax/conf/model/{smoke,tiny,paper}.yaml`` only override sizes. Nothing else in
jepax writes a model default: every module takes its sizes from these dataclasses.

Shape letters: B batch, T time, K object slots, D latent (``ModelConfig.embed_dim``),
A action chunk width (``ModelConfig.action_dim``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from jepax.data.batch import CHUNK_ACTION_DIM


@dataclass
class VisionConfig:
    """The ViT image encoder (HF-transformers ``ViTModel``, LeWM's ``vit_hf`` layout)."""

    image_size: int = 224
    """S: side of the square input frames, in pixels (LeWM: 224)."""
    patch_size: int = 14
    """Side of one ViT patch in pixels; image_size must be a multiple of it (LeWM: 14)."""
    hidden_size: int = 192
    """ViT width; the CLS token has this width (ViT-Tiny: 192)."""
    num_layers: int = 12
    """Number of ViT blocks (ViT-Tiny: 12)."""
    num_heads: int = 3
    """Attention heads per ViT block (ViT-Tiny: 3)."""
    mlp_ratio: int = 4
    """ViT feed-forward width as a multiple of hidden_size (HF/timm ViTs: 4)."""


@dataclass
class PredictorConfig:
    """LeWM's ``ARPredictor``: a causal transformer with AdaLN-zero action conditioning."""

    depth: int = 6
    """Number of conditional transformer blocks (paper: 6)."""
    heads: int = 16
    """Attention heads (paper: 16)."""
    dim_head: int = 64
    """Width of one attention head (paper: 64); heads * dim_head need not equal embed_dim."""
    mlp_dim: int = 2048
    """Feed-forward hidden width (paper: 2048)."""
    dropout: float = 0.1
    """Dropout inside attention and feed-forward (paper: 0.1)."""
    emb_dropout: float = 0.0
    """Dropout on the input latents after the positional embedding (LeWM: 0.0)."""


@dataclass
class ActionEncoderConfig:
    """LeWM's ``Embedder``: a 1x1 Conv1d smoothing layer then a 2-layer SiLU MLP."""

    smoothed_dim: int = 10
    """Output channels of the 1x1 Conv1d over the action chunk (LeWM default: 10)."""
    mlp_scale: int = 4
    """Hidden width of the MLP as a multiple of embed_dim (LeWM default: 4)."""


@dataclass
class PhysicalConfig:
    """The physical encoder h_phi over the unified privileged-state token set (Section 4)."""

    width: int = 192
    """Transformer width (paper: 192)."""
    depth: int = 3
    """Number of masked self-attention blocks (paper: 3)."""
    heads: int = 4
    """Attention heads in every block and in the pooling attention (paper: 4)."""
    ffn_dim: int = 256
    """Feed-forward hidden width of every block (paper: 256)."""
    embed_hidden: int = 512
    """Hidden width of the per-token input MLPs (object 527 -> width, effector 13 -> width)."""
    head_hidden: int = 512
    """Hidden width of the output MLP (width -> embed_dim) after attention pooling."""
    dropout: float = 0.0
    """Dropout inside the blocks (the paper states none for the physical encoder)."""


@dataclass
class HeadConfig:
    """The auxiliary MLP heads of Regress, Fut-abs and Fut-delta (Appendix H, I)."""

    hidden: int = 512
    """Width of the 2-layer MLP heads (paper: 512)."""


@dataclass
class ModelConfig:
    """All model sizes of every arm; the deployed visual model uses vision..pred_proj only."""

    embed_dim: int = 192
    """D: the latent width shared by both branches, the predictor and the action embedding."""
    history: int = 3
    """H: latent frames of history the predictor sees (paper: 3). Datasets must use <= H."""
    action_dim: int = CHUNK_ACTION_DIM
    """A: width of one action chunk (5 env steps x 5 action dims = 25)."""
    projector_hidden: int = 2048
    """Hidden width of LeWM's BatchNorm MLP projector and of the predictor's output MLP."""
    vision: VisionConfig = field(default_factory=VisionConfig)
    """The ViT image encoder."""
    predictor: PredictorConfig = field(default_factory=PredictorConfig)
    """The action-conditioned predictor g_psi."""
    action_encoder: ActionEncoderConfig = field(default_factory=ActionEncoderConfig)
    """The action-chunk embedder."""
    physical: PhysicalConfig = field(default_factory=PhysicalConfig)
    """The physical encoder h_phi (training only; never deployed)."""
    head: HeadConfig = field(default_factory=HeadConfig)
    """The Regress / Fut-* heads (training only; never deployed)."""


def as_model_config(cfg: object) -> ModelConfig:
    """Return ``cfg`` as a ``ModelConfig`` dataclass (accepts a dataclass, DictConfig or dict).

    Missing fields take the defaults above and unknown fields raise, via OmegaConf's schema.
    """
    if isinstance(cfg, ModelConfig):
        return cfg
    from omegaconf import OmegaConf

    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(ModelConfig), cfg))
