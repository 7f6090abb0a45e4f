"""`jepax probe latents`: encode corpus rows with a frozen deployed encoder into a latents file.

    jepax probe latents run=runs/jepax data=runs/corpus-tiny out=runs/jepax/latents.npz

`run` is a run directory (its `deploy/` is used) or any LeWM checkpoint folder
(`weights.pt` + `config.json`), so a LeWM model can be probed the same way. Rows of the chosen
splits are encoded frame by frame (batched, no gradients; bf16 autocast on CUDA), episode by
episode in time order. The latents file's `split` marks training-split episodes as fit (0) and
the others as evaluate (1); its `target` is the paper's 15-d decoding target: the manipulated
object's (slot 0) position and the effector position, normalized with the corpus's
training-split statistics, and the object's rotation as a raw flattened 3x3 matrix.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from jepax.data.corpus import CorpusError, iter_episodes, open_corpus
from jepax.eval.probes.latents import save_latents
from jepax.models.world_model import VisualWorldModel
from jepax.state.schema import POS_SLICE

TARGET_GROUPS = {
    "object_pos": [0, 1, 2],
    "object_rot": list(range(3, 12)),
    "effector_pos": [12, 13, 14],
}
EE_POS = slice(9, 12)  # position columns inside the effector token [R | t | opening]


def load_deployed(run: str | Path, device: str = "cpu") -> VisualWorldModel:
    """The deployed visual world model of a run directory, or of a LeWM checkpoint (its folder
    or one of its weights files, ``weights_epoch_3.pt``)."""
    from jepax.models.lewm_interop import load_lewm

    run = Path(run)
    target = run / "deploy" if (run / "deploy" / "weights.pt").exists() else run
    if target.is_dir() and not list(target.glob("*.pt")):
        raise FileNotFoundError(
            f"{run}: no deploy/weights.pt (a jepax run) and no weights file (a LeWM checkpoint)"
        )
    return load_lewm(target, map_location=device).to(device).eval()


def pick_device(name: str) -> str:
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return name


@torch.inference_mode()
def encode_frames(model: VisualWorldModel, frames: np.ndarray, batch: int, device: str):
    """Latents of frames uint8 (N, S, S, 3) -> float32 (N, D), in batches of `batch`."""
    out = []
    bf16 = device.startswith("cuda") and torch.cuda.is_bf16_supported()
    for i in range(0, len(frames), batch):
        x = torch.from_numpy(np.ascontiguousarray(frames[i : i + batch])).to(device)[:, None]
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=bf16):
            z = model.encode(x)[:, 0]
        out.append(z.float().cpu().numpy())
    return np.concatenate(out, 0)


def encode_corpus(
    run: str | Path,
    data: str | Path,
    out: str | Path,
    splits: tuple[str, ...] = ("train", "test"),
    batch: int = 256,
    device: str = "auto",
    max_episodes: int | None = None,
) -> dict:
    """Write the latents file `out` for the episodes of `splits`; return its protocol."""
    t0 = time.time()
    device = pick_device(device)
    model = load_deployed(run, device)
    data = Path(data)
    m = open_corpus(data)
    size = model.cfg.vision.image_size
    if m["image_size"] != size:
        raise CorpusError(f"{data}: {m['image_size']} px frames, the model expects {size} px")
    norm = m["norm"]
    obj_mean = np.asarray(norm["obj_mean"], np.float32)[POS_SLICE]
    obj_std = np.asarray(norm["obj_std"], np.float32)[POS_SLICE]
    ee_mean = np.asarray(norm["ee_mean"], np.float32)[EE_POS]
    ee_std = np.asarray(norm["ee_std"], np.float32)[EE_POS]
    ids = sorted(i for s in splits for i in m["splits"][s])
    if max_episodes is not None:
        ids = ids[:max_episodes]
    fit = set(m["splits"]["train"])
    keys = ("z", "action", "episode", "object", "effector", "split")
    cols: dict[str, list] = {k: [] for k in keys}
    has_object = False
    for i, h, r in iter_episodes(data, m, ids):
        n = r.stop - r.start
        has_object |= bool(h["slot_mask"][m["episodes"][i]["index"]][0])
        cols["z"].append(encode_frames(model, h["pixels"][r], batch, device))
        cols["action"].append(h["action"][r].astype(np.float32))
        cols["episode"].append(np.full(n, i, np.int64))
        obj_pos = (h["obj_pos"][r][:, 0] - obj_mean) / obj_std
        cols["object"].append(np.concatenate([obj_pos, h["obj_rot"][r][:, 0]], -1))
        cols["effector"].append((h["ee_pos"][r] - ee_mean) / ee_std)
        cols["split"].append(np.full(n, 0 if i in fit else 1, np.int8))
    arrays = {k: np.concatenate(v, 0) for k, v in cols.items()}
    # Scenes without any object (Two-Room's agent-only scene) decode the effector alone.
    groups = TARGET_GROUPS if has_object else {"effector_pos": [0, 1, 2]}
    parts = [arrays["object"], arrays["effector"]] if has_object else [arrays["effector"]]
    arrays["target"] = np.concatenate(parts, -1).astype(np.float32)
    save_latents(
        out,
        z=arrays["z"],
        action=arrays["action"],
        episode=arrays["episode"],
        target=arrays["target"],
        target_groups=groups,
        split=arrays["split"],
    )
    return {
        "run": str(Path(run).resolve()),
        "data": str(data.resolve()),
        "splits": list(splits),
        "rows": int(len(arrays["z"])),
        "episodes": len(ids),
        "dim": int(arrays["z"].shape[1]),
        "fit_rows": int((arrays["split"] == 0).sum()),
        "device": device,
        "wall_s": time.time() - t0,
    }
