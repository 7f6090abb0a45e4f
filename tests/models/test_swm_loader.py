"""Round trips through stable-worldmodel 0.1.1's *own* checkpoint functions.

jepax run -> `jepax export` -> swm's `load_pretrained` gives the same embeddings and
predictions as the run's deployed model; a folder written by swm's `save_pretrained` (in its
training script's layout: `weights_epoch_{N}.pt`, the model under `"model"` of the training
config) feeds `jepax probe latents run=<folder>` and yields the run's latents. Skipped only where
stable-worldmodel is not installed (CI installs it: `scripts/setup.sh`).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from jepax.cli import main
from jepax.data.corpus import iter_episodes, open_corpus
from jepax.eval.probes.encode import load_deployed
from jepax.models.lewm_interop import LAYOUTS, load_lewm
from jepax.models.vit import IMAGENET_MEAN, IMAGENET_STD


@pytest.fixture(scope="module")
def swm_checkpoint_api():
    from jepax.envs.lewm.swm import SWMUnavailable, load_swm_models

    try:
        return load_swm_models()
    except SWMUnavailable as e:
        pytest.skip(str(e))


def _window(corpus, T: int = 4) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixels uint8 (1, T, S, S, 3) and actions (1, T, A) of the first episode of a corpus."""
    manifest = open_corpus(corpus)
    for _, h, rows in iter_episodes(corpus, manifest, [0]):  # the shard is open inside the loop
        px = torch.from_numpy(h["pixels"][rows][:T])[None]
        act = torch.from_numpy(h["action"][rows][:T].astype(np.float32))[None]
    return px, act


def _swm_pixels(px: torch.Tensor) -> torch.Tensor:
    """What swm's image transform hands its model: float (B, T, 3, S, S), ImageNet-normalized."""
    mean = torch.tensor(IMAGENET_MEAN).view(1, 1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 1, 3, 1, 1)
    return (px.permute(0, 1, 4, 2, 3).float() / 255 - mean) / std


def test_export_loads_with_swm_load_pretrained(
    tmp_path, smoke_run, smoke_corpus, swm_checkpoint_api
):
    load_pretrained, _ = swm_checkpoint_api
    out = tmp_path / "exported"
    main(["export", f"run={smoke_run}", f"out={out}"])
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "weights.pt"]

    swm_model = load_pretrained(str(out)).eval()  # Hydra-instantiated, strict load_state_dict
    assert type(swm_model).__module__.startswith("stable_worldmodel.wm.lewm")
    ours = load_deployed(smoke_run)
    px, act = _window(smoke_corpus)
    with torch.no_grad():
        info = swm_model.encode({"pixels": _swm_pixels(px), "action": act})
        z = ours.encode(px)
        torch.testing.assert_close(info["emb"], z, rtol=0, atol=1e-6)
        H = ours.cfg.history
        torch.testing.assert_close(
            swm_model.predict(info["emb"][:, :H], info["act_emb"][:, :H]),
            ours.predict_sequence(z[:, :H], act[:, :H]),
            rtol=0,
            atol=1e-6,
        )


def test_swm_saved_training_folder_feeds_probe_latents(
    tmp_path, smoke_run, smoke_corpus, swm_checkpoint_api
):
    from omegaconf import OmegaConf

    load_pretrained, save_pretrained = swm_checkpoint_api
    main(["export", f"run={smoke_run}", f"out={tmp_path / 'exported'}"])
    model = load_pretrained(str(tmp_path / "exported"))
    section = json.loads((tmp_path / "exported" / "config.json").read_text())
    section.pop("jepax")  # what swm itself writes: the model config alone, no jepax block
    training_config = OmegaConf.create({"model": section, "trainer": {"max_epochs": 2}})
    swm_run = tmp_path / "swm_run"  # absolute: swm resolves it under its cache dir unchanged
    save_pretrained(model, str(swm_run), config=training_config, filename="weights_epoch_2.pt")
    assert "model" in json.loads((swm_run / "config.json").read_text())

    main(["probe", "latents", f"run={swm_run}", f"data={smoke_corpus}", f"out={tmp_path / 'a'}"])
    main(["probe", "latents", f"run={smoke_run}", f"data={smoke_corpus}", f"out={tmp_path / 'b'}"])
    a, b = np.load(tmp_path / "a.npz"), np.load(tmp_path / "b.npz")
    np.testing.assert_allclose(a["z"], b["z"], rtol=0, atol=1e-5)
    np.testing.assert_array_equal(a["episode"], b["episode"])


@pytest.mark.parametrize("layout", LAYOUTS)
def test_export_layouts_round_trip_into_jepax(tmp_path, smoke_run, smoke_corpus, layout):
    out = tmp_path / layout
    main(["export", f"run={smoke_run}", f"out={out}", f"layout={layout}"])
    cfg = json.loads((out / "config.json").read_text())
    keys = torch.load(out / "weights.pt", weights_only=True).keys()
    if layout == "swm":
        assert cfg["_target_"] == "stable_worldmodel.wm.lewm.LeWM"
        assert cfg["encoder"]["_target_"] == "transformers.ViTModel"
    else:  # the released checkpoints: le-wm's names, transformers-4.x ViT keys
        assert cfg["_target_"] == "jepa.JEPA"
        assert cfg["predictor"]["_target_"] == "module.ARPredictor"
        assert any(k.startswith("encoder.encoder.layer.0.attention.attention.query") for k in keys)
    assert cfg["jepax"]["layout"] == layout and cfg["jepax"]["arm"] == "visual"
    px, _ = _window(smoke_corpus)
    with torch.no_grad():
        torch.testing.assert_close(load_lewm(out).encode(px), load_deployed(smoke_run).encode(px))


def test_export_refuses_a_folder_of_something_else(tmp_path, smoke_run, capsys):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(SystemExit, match=r"already holds notes.txt, not a jepax export"):
        main(["export", f"run={smoke_run}", f"out={out}"])
    assert (out / "notes.txt").read_text() == "mine"
    with pytest.raises(SystemExit, match=r"layout must be one of swm, lewm-repo, got 'hf'"):
        main(["export", f"run={smoke_run}", f"out={tmp_path / 'x'}", "layout=hf"])
    assert not (tmp_path / "x").exists()
    # a previous export is replaced in place
    main(["export", f"run={smoke_run}", f"out={tmp_path / 'again'}"])
    main(["export", f"run={smoke_run}", f"out={tmp_path / 'again'}", "layout=lewm-repo"])
    again = json.loads((tmp_path / "again" / "config.json").read_text())
    assert again["jepax"]["layout"] == "lewm-repo"
