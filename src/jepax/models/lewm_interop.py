"""Read and write LeWM checkpoints: a ``weights.pt`` state dict plus a ``config.json``.

LeWM publishes a model as two files: ``weights.pt``, the state dict of its world-model module
(``encoder.*``, ``predictor.*``, ``action_encoder.*``, ``projector.*``, ``pred_proj.*``), and
``config.json``, the resolved Hydra model config, which a loader instantiates::

    {"_target_": "stable_worldmodel.wm.lewm.LeWM", "embed_dim": 192, "history_size": 3,
     "encoder": {"_target_": ..., "patch_size": 14, "image_size": 224, ...},
     "predictor": {"_target_": "stable_worldmodel.wm.lewm.module.Predictor", "num_frames": 3,
                   "depth": 6, "heads": 16, "mlp_dim": 2048, "dim_head": 64, "input_dim": 192,
                   "hidden_dim": 192, "output_dim": 192, "dropout": 0.1, "emb_dropout": 0.0},
     "action_encoder": {"_target_": "...module.Embedder", "input_dim": 10, "emb_dim": 192},
     "projector": {"_target_": "...module.MLP", "input_dim": 192, "hidden_dim": 2048, ...},
     "pred_proj": {"_target_": "...module.MLP", "input_dim": 192, "hidden_dim": 2048, ...}}

Two layouts exist, and ``export_lewm(layout=...)`` writes either (``LAYOUTS``):

- ``"swm"`` (the default): stable-worldmodel 0.1.1's classes (``stable_worldmodel.wm.lewm.LeWM``
  and ``...module.{Predictor, Embedder, MLP}``), the encoder as ``transformers.ViTModel`` built
  from a ``transformers.ViTConfig`` (what ``vit_hf`` builds, without needing
  stable-pretraining), and the ViT weights under the *installed* transformers' names. This is
  what ``stable_worldmodel.wm.utils.load_pretrained`` instantiates and loads strictly with what
  ``scripts/setup.sh`` installs.
- ``"lewm-repo"``: the le-wm repository's names (``jepa.JEPA``, ``module.ARPredictor``,
  ``stable_pretraining.backbone.utils.vit_hf``) and transformers-4.x ViT key names, the layout of
  LeWM's released ``weights.pt`` files.

Reading accepts both, plus swm's training-script ``config.json`` (the whole training config with
the model under ``"model"``). transformers 4.x names the ViT blocks
``encoder.layer.<i>.attention.attention.query`` ..., transformers >= 5 ``layers.<i>.attention.
q_proj`` ...; weights are translated to whichever the installed version needs (LeWM's own
``load_weights.py`` does this same translation).

``deploy/config.json`` written by jepax adds a ``"jepax"`` block (the full ``ModelConfig``, the
layout, image normalization and action conventions) that LeWM's loaders pass on and ignore.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf

from jepax.atomic import atomic_path, write_text_atomic
from jepax.models.config import ModelConfig, VisionConfig
from jepax.models.vit import IMAGENET_MEAN, IMAGENET_STD, VIT_SIZES
from jepax.models.world_model import VisualWorldModel

LEWM_PARTS = ("encoder", "predictor", "action_encoder", "projector", "pred_proj")
"""Top-level modules of LeWM's ``JEPA`` (and of ``VisualWorldModel``), in state-dict order."""

# (transformers 4.x name, transformers >= 5 name) for the pieces of one ViT block, applied to
# the part of a key after "encoder.encoder.layer.<i>." / "encoder.layers.<i>.". Order matters:
# "attention.output.dense" must be rewritten before the bare "output.dense".
_VIT_BLOCK_RENAMES = (
    ("attention.attention.query.", "attention.q_proj."),
    ("attention.attention.key.", "attention.k_proj."),
    ("attention.attention.value.", "attention.v_proj."),
    ("attention.output.dense.", "attention.o_proj."),
    ("intermediate.dense.", "mlp.fc1."),
    ("output.dense.", "mlp.fc2."),
)
_LEGACY_BLOCK = re.compile(r"^encoder\.encoder\.layer\.(\d+)\.(.*)$")
_MODERN_BLOCK = re.compile(r"^encoder\.layers\.(\d+)\.(.*)$")


class CheckpointError(ValueError):
    """A LeWM checkpoint folder is not what its files say: an unreadable or incomplete
    config.json, or weights whose tensors disagree with it."""


def _to_modern(key: str) -> str:
    m = _LEGACY_BLOCK.match(key)
    if not m:
        return key
    rest = m.group(2)
    for old, new in _VIT_BLOCK_RENAMES:
        if rest.startswith(old):
            rest = new + rest[len(old) :]
            break
    return f"encoder.layers.{m.group(1)}.{rest}"


def _to_legacy(key: str) -> str:
    m = _MODERN_BLOCK.match(key)
    if not m:
        return key
    rest = m.group(2)
    for old, new in _VIT_BLOCK_RENAMES:
        if rest.startswith(new):
            rest = old + rest[len(new) :]
            break
    return f"encoder.encoder.layer.{m.group(1)}.{rest}"


def to_legacy_layout(state_dict: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Rename ViT keys to the transformers-4.x layout of LeWM's released ``weights.pt``."""
    return {_to_legacy(k): v for k, v in state_dict.items()}


def to_installed_layout(
    state_dict: dict[str, torch.Tensor], model: VisualWorldModel
) -> dict[str, torch.Tensor]:
    """Rename ViT keys to the layout of the installed transformers, whichever the input uses."""
    modern = any(_MODERN_BLOCK.match(k) for k in model.state_dict())
    convert = _to_modern if modern else _to_legacy
    return {convert(k): v for k, v in state_dict.items()}


def _unwrap(obj: Any, path: Path) -> dict[str, torch.Tensor]:
    """Accept a bare state dict or a checkpoint wrapping one (under "state_dict" or "model")."""
    if isinstance(obj, torch.nn.Module):
        obj = obj.state_dict()
    if isinstance(obj, dict):
        for key in ("state_dict", "model"):
            if key in obj and isinstance(obj[key], dict):
                obj = obj[key]
                break
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise CheckpointError(
            f"{path}: expected a LeWM state dict (name -> tensor), got {type(obj)}"
        )
    # Lightning / stable-pretraining wrappers save the JEPA under a "model." prefix.
    if obj and all(k.startswith("model.") for k in obj):
        obj = {k[len("model.") :]: v for k, v in obj.items()}
    return obj


def _need(d: dict, key: str, where: str) -> Any:
    if key not in d:
        raise CheckpointError(f"{where}: missing field {key!r} (LeWM config.json layout expected)")
    return d[key]


def model_config_from_lewm(cfg: dict[str, Any], where: str = "config.json") -> ModelConfig:
    """Translate a LeWM ``config.json`` dict into a jepax ``ModelConfig``.

    A ``"jepax"`` block (written by ``export_lewm``) is authoritative when present; otherwise the
    LeWM fields are read and every size LeWM does not record keeps LeWM's value.
    """
    if "jepax" in cfg and "model" in cfg["jepax"]:
        base = OmegaConf.structured(ModelConfig)
        return OmegaConf.to_object(OmegaConf.merge(base, cfg["jepax"]["model"]))
    enc = _need(cfg, "encoder", where)
    pred = _need(cfg, "predictor", where)
    act = _need(cfg, "action_encoder", where)
    proj = _need(cfg, "projector", where)
    if isinstance(enc.get("config"), dict):  # transformers.ViTModel(config=ViTConfig(...))
        enc = enc["config"]
    size = enc.get("size", "tiny")
    if size not in VIT_SIZES:
        raise CheckpointError(
            f"{where}: encoder.size={size!r}, expected one of {sorted(VIT_SIZES)}"
        )
    hidden, layers, heads = VIT_SIZES[size]
    hidden = enc.get("hidden_size", hidden)
    m = OmegaConf.structured(ModelConfig)
    m.embed_dim = int(_need(pred, "input_dim", f"{where}: predictor"))
    m.history = int(_need(pred, "num_frames", f"{where}: predictor"))
    m.action_dim = int(_need(act, "input_dim", f"{where}: action_encoder"))
    m.projector_hidden = int(_need(proj, "hidden_dim", f"{where}: projector"))
    m.vision.image_size = int(_need(enc, "image_size", f"{where}: encoder"))
    m.vision.patch_size = int(_need(enc, "patch_size", f"{where}: encoder"))
    m.vision.hidden_size = int(hidden)
    m.vision.num_layers = int(enc.get("num_hidden_layers", layers))
    m.vision.num_heads = int(enc.get("num_attention_heads", heads))
    m.vision.mlp_ratio = int(enc.get("intermediate_size", 4 * hidden)) // int(hidden)
    for field in ("depth", "heads", "mlp_dim"):
        setattr(m.predictor, field, int(_need(pred, field, f"{where}: predictor")))
    m.predictor.dim_head = int(pred.get("dim_head", 64))
    m.predictor.dropout = float(pred.get("dropout", 0.0))
    m.predictor.emb_dropout = float(pred.get("emb_dropout", 0.0))
    m.action_encoder.smoothed_dim = int(act.get("smoothed_dim", 10))
    m.action_encoder.mlp_scale = int(act.get("mlp_scale", 4))
    for key, want in (("hidden_dim", m.embed_dim), ("output_dim", m.embed_dim)):
        got = pred.get(key, want)
        if int(got) != want:
            raise CheckpointError(
                f"{where}: predictor.{key}={got}, jepax needs {want} (= input_dim)"
            )
    if int(proj.get("input_dim", hidden)) != hidden:
        raise CheckpointError(f"{where}: projector.input_dim must equal the ViT width {hidden}")
    return OmegaConf.to_object(m)


LAYOUTS = ("swm", "lewm-repo")
"""Checkpoint layouts ``export_lewm`` writes (module docstring); the first is the default."""

_TARGETS = {
    "swm": {
        "model": "stable_worldmodel.wm.lewm.LeWM",
        "predictor": "stable_worldmodel.wm.lewm.module.Predictor",
        "action_encoder": "stable_worldmodel.wm.lewm.module.Embedder",
        "mlp": "stable_worldmodel.wm.lewm.module.MLP",
    },
    "lewm-repo": {
        "model": "jepa.JEPA",
        "predictor": "module.ARPredictor",
        "action_encoder": "module.Embedder",
        "mlp": "module.MLP",
    },
}


def _check_layout(layout: str) -> None:
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")


def _encoder_config(v: VisionConfig, layout: str) -> dict[str, Any]:
    if layout == "swm":  # plain transformers: instantiable wherever swm's loader runs
        return {
            "_target_": "transformers.ViTModel",
            "config": {
                "_target_": "transformers.ViTConfig",
                "hidden_size": v.hidden_size,
                "num_hidden_layers": v.num_layers,
                "num_attention_heads": v.num_heads,
                "intermediate_size": v.mlp_ratio * v.hidden_size,
                "image_size": v.image_size,
                "patch_size": v.patch_size,
            },
            "add_pooling_layer": False,
            "use_mask_token": False,
        }
    size = next(
        (n for n, s in VIT_SIZES.items() if s == (v.hidden_size, v.num_layers, v.num_heads)),
        None,
    )
    encoder: dict[str, Any] = {
        "_target_": "stable_pretraining.backbone.utils.vit_hf",
        "size": size or "tiny",
        "patch_size": v.patch_size,
        "image_size": v.image_size,
        "pretrained": False,
        "use_mask_token": False,
    }
    if size is None or v.mlp_ratio != 4:
        # vit_hf applies extra ViTConfig kwargs after the size preset.
        encoder.update(
            hidden_size=v.hidden_size,
            num_hidden_layers=v.num_layers,
            num_attention_heads=v.num_heads,
            intermediate_size=v.mlp_ratio * v.hidden_size,
        )
    return encoder


def lewm_config(
    cfg: ModelConfig, extra: dict[str, Any] | None = None, layout: str = "swm"
) -> dict[str, Any]:
    """The LeWM ``config.json`` dict of a jepax model in ``layout``, plus the ``"jepax"`` block."""
    _check_layout(layout)
    import transformers

    targets = _TARGETS[layout]
    v = cfg.vision
    p = cfg.predictor
    D = cfg.embed_dim
    mlp = {
        "_target_": targets["mlp"],
        "input_dim": D,
        "hidden_dim": cfg.projector_hidden,
        "output_dim": D,
        "norm_fn": {"_target_": "torch.nn.BatchNorm1d", "_partial_": True},
    }
    return {
        "_target_": targets["model"],
        "embed_dim": D,
        "history_size": cfg.history,
        "encoder": _encoder_config(v, layout),
        "predictor": {
            "_target_": targets["predictor"],
            "num_frames": cfg.history,
            "input_dim": D,
            "hidden_dim": D,
            "output_dim": D,
            "depth": p.depth,
            "heads": p.heads,
            "mlp_dim": p.mlp_dim,
            "dim_head": p.dim_head,
            "dropout": p.dropout,
            "emb_dropout": p.emb_dropout,
        },
        "action_encoder": {
            "_target_": targets["action_encoder"],
            "input_dim": cfg.action_dim,
            "emb_dim": D,
            "smoothed_dim": cfg.action_encoder.smoothed_dim,
            "mlp_scale": cfg.action_encoder.mlp_scale,
        },
        "projector": {**mlp, "input_dim": v.hidden_size},
        "pred_proj": dict(mlp),
        "jepax": {
            "model": asdict(cfg),
            "layout": layout,
            "vit_key_names": (
                "transformers 4.x"
                if layout == "lewm-repo"
                else f"transformers {transformers.__version__} (as installed at export)"
            ),
            "pixels": "uint8 (B, T, S, S, 3) RGB; the model divides by 255 and normalizes",
            "image_mean": list(IMAGENET_MEAN),
            "image_std": list(IMAGENET_STD),
            "action": "chunks of 5 env steps x 5 dims, time-major, raw values in [-1, 1]",
            **(extra or {}),
        },
    }


def load_lewm_state(
    model: VisualWorldModel, state_dict: dict[str, torch.Tensor], where: str = "checkpoint"
) -> None:
    """Copy a LeWM-layout state dict (either ViT naming) into ``model``, strictly.

    Raises:
        CheckpointError: a tensor is missing, unexpected or of another shape than the model
            built from config.json (one line naming the first and how many).
    """
    sd = to_installed_layout(state_dict, model)
    own = model.state_dict()
    wrong = [k for k, v in sd.items() if k in own and tuple(v.shape) != tuple(own[k].shape)]
    if wrong:
        k = wrong[0]
        raise CheckpointError(
            f"{where}: the weights and config.json disagree on {len(wrong)} tensor(s), e.g. "
            f"{k} is {tuple(sd[k].shape)} in the weights but {tuple(own[k].shape)} in the model "
            "config.json describes; restore the config.json written with these weights"
        )
    missing, unexpected = model.load_state_dict(sd, strict=False)
    if missing or unexpected:
        raise CheckpointError(
            "LeWM state dict does not match the model: "
            f"missing {sorted(missing)[:8]}{'...' if len(missing) > 8 else ''}, "
            f"unexpected {sorted(unexpected)[:8]}{'...' if len(unexpected) > 8 else ''}"
        )


def resolve_checkpoint(path: str | os.PathLike) -> tuple[Path, Path]:
    """(weights file, config.json) of a LeWM checkpoint given as a file or a folder.

    A ``.pt`` path is that file (swm's training script writes ``weights_epoch_{N}.pt``); a
    folder means its newest weights file (the highest epoch, or by modification time beside a
    plain ``weights.pt``), said on stderr when there is a choice. ``config.json`` sits beside it.

    Raises:
        FileNotFoundError: the file, or any weights file in the folder, or config.json is missing.
    """
    import re
    import sys

    path = Path(path)
    if path.suffix == ".pt":
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such weights file")
        weights = path
    else:
        if not path.is_dir():
            raise FileNotFoundError(
                f"{path}: no such run directory, LeWM checkpoint folder or .pt file"
            )
        found = [p for p in path.glob("*.pt") if p.is_file()]
        if not found:
            raise FileNotFoundError(f"{path}: no weights file (*.pt) in the folder")

        def epoch(p: Path) -> int:
            m = re.fullmatch(r"weights_epoch_(\d+)\.pt", p.name)
            return int(m.group(1)) if m else -1

        if all(epoch(p) >= 0 for p in found):  # swm's training script: the last epoch
            weights = max(found, key=epoch)
        else:
            weights = max(found, key=lambda p: p.stat().st_mtime_ns)
        if len(found) > 1:
            print(
                f"load_lewm: {path} holds {len(found)} weights files; loading {weights.name} "
                "(the newest; pass the file to choose another)",
                file=sys.stderr,
            )
    config = weights.parent / "config.json"
    if not config.is_file():
        raise FileNotFoundError(f"{config}: missing (a LeWM checkpoint is weights + config.json)")
    return weights, config


def lewm_model_section(cfg: dict[str, Any]) -> dict[str, Any]:
    """The model part of a LeWM ``config.json``: the file itself (le-wm's layout, and swm's
    ``save_pretrained(config_key="model")``), or its ``"model"`` entry (swm 0.1.1's training
    script saves the whole training config)."""
    if "encoder" not in cfg and "jepax" not in cfg and isinstance(cfg.get("model"), dict):
        return cfg["model"]
    return cfg


def load_lewm(
    path: str | os.PathLike, map_location: str | torch.device = "cpu"
) -> VisualWorldModel:
    """Load a LeWM checkpoint (a weights file + ``config.json``) as a jepax model.

    Args:
        path: a weights file (``weights.pt``, ``weights_epoch_3.pt``: that file is loaded) or
            the folder holding it (its newest weights file; see ``resolve_checkpoint``).
        map_location: where tensors are loaded.

    Returns:
        A ``VisualWorldModel`` in eval mode.
    """
    weights, config = resolve_checkpoint(path)
    raw = json.loads(config.read_text())
    cfg = model_config_from_lewm(lewm_model_section(raw), where=str(config))
    model = VisualWorldModel(cfg)
    obj = torch.load(weights, map_location=map_location, weights_only=True)
    load_lewm_state(model, _unwrap(obj, weights), where=str(weights.parent))
    return model.eval()


def export_lewm(
    model: VisualWorldModel,
    folder: str | os.PathLike,
    extra: dict[str, Any] | None = None,
    layout: str = "swm",
) -> Path:
    """Write ``folder/weights.pt`` + ``folder/config.json`` in one of LeWM's layouts.

    Files are written under temporary names and renamed, so a reader never sees half a file.

    Args:
        model: the deployed model.
        folder: output directory (created).
        extra: entries added to the ``"jepax"`` block of ``config.json`` (arm, run, step...).
        layout: ``"swm"`` (stable-worldmodel's ``load_pretrained`` with the installed
            transformers) or ``"lewm-repo"`` (le-wm's class names, transformers-4.x keys).

    Returns:
        The folder.
    """
    _check_layout(layout)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    sd = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    if layout == "lewm-repo":
        sd = to_legacy_layout(sd)
    with atomic_path(folder / "weights.pt") as tmp:
        torch.save(sd, tmp)
    write_text_atomic(
        folder / "config.json", json.dumps(lewm_config(model.cfg, extra, layout), indent=2)
    )
    return folder


@dataclass
class ExportConfig:
    """`jepax export run=<dir> out=<folder> [layout=swm|lewm-repo]`."""

    run: str = ""
    """A jepax run directory (its ``deploy/``), or a LeWM checkpoint folder / weights file."""
    out: str = ""
    """Folder written: ``weights.pt`` + ``config.json``, nothing else (swm's ``load_pretrained``
    wants exactly one ``.pt`` file in a folder)."""
    layout: str = "swm"
    """``swm`` (loads with stable-worldmodel 0.1.1's ``load_pretrained`` and the installed
    transformers) or ``lewm-repo`` (the le-wm repository's names, transformers-4.x keys)."""
    allow_partial: bool = False
    """Export a jepax run that has not finished its training budget (refused otherwise)."""


_RUN_FIELDS = ("arm", "epoch", "step", "budget_steps", "finished", "run", "seed")
"""Entries of a deployed model's ``"jepax"`` block that an export carries over."""


def _replaceable(folder: Path) -> bool:
    """An empty folder, or a previous export (weights.pt + config.json with a "jepax" block)."""
    present = {p.name for p in folder.iterdir()}
    if not present:
        return True
    if present != {"weights.pt", "config.json"}:
        return False
    try:
        return "jepax" in json.loads((folder / "config.json").read_text())
    except ValueError:
        return False


def export_checkpoint(c: ExportConfig) -> Path:
    """Re-write the model of ``c.run`` as a LeWM checkpoint folder in ``c.layout``.

    Raises:
        ValueError: bad layout, or ``c.out`` holds files that are not a previous export.
        FileNotFoundError: ``c.run`` holds no model.
    """
    _check_layout(c.layout)
    src = Path(c.run)
    if (src / "deploy" / "weights.pt").is_file():
        src = src / "deploy"
    out = Path(c.out)
    if out.is_file():
        raise ValueError(f"out={out} is a file; expected a folder for weights.pt + config.json")
    if out.is_dir() and not _replaceable(out):
        present = ", ".join(sorted(p.name for p in out.iterdir()))
        raise ValueError(
            f"out={out} already holds {present}, not a jepax export; use an empty or new folder"
        )
    weights, config = resolve_checkpoint(src)
    model = load_lewm(weights)
    block = lewm_model_section(json.loads(config.read_text())).get("jepax", {})
    extra = {k: block[k] for k in _RUN_FIELDS if k in block}
    extra["exported_from"] = str(weights)
    return export_lewm(model, out, extra=extra, layout=c.layout)
