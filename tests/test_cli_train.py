"""`jepax train` end to end on a real smoke corpus, for every arm."""

import json

import numpy as np
import pytest
import torch

from jepax.cli import main
from jepax.objectives import ARMS


@pytest.mark.parametrize("arm", sorted(ARMS))
def test_train_every_arm_on_smoke_corpus(arm, smoke_corpus, tmp_path):
    out = tmp_path / arm
    main(
        [
            "train",
            f"arm={arm}",
            f"data={smoke_corpus}",
            "preset=smoke",
            f"out={out}",
            "train.epochs=1",
        ]
    )
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    train_rows = [r for r in rows if r["split"] == "train"]
    assert train_rows and all(torch.isfinite(torch.tensor(r["loss"])) for r in train_rows)
    assert (out / "deploy" / "weights.pt").exists() and (out / "deploy" / "config.json").exists()
    assert (out / "ckpt" / "last.ckpt").exists() and (out / "config.yaml").exists()


def test_train_rejects_mismatched_image_size(smoke_corpus, tmp_path):
    with pytest.raises(SystemExit, match="px"):
        main(["train", "arm=visual", f"data={smoke_corpus}", "preset=tiny", f"out={tmp_path}"])


def test_train_rejects_unknown_arm(smoke_corpus, tmp_path):
    with pytest.raises((SystemExit, KeyError, ValueError), match="arm"):
        main(["train", "arm=telepathy", f"data={smoke_corpus}", "preset=smoke", f"out={tmp_path}"])


def test_missing_corpus_is_one_clear_line(tmp_path):
    with pytest.raises(SystemExit, match="manifest.json"):
        main(["train", f"data={tmp_path / 'nowhere'}", "preset=smoke"])


@pytest.mark.parametrize("arm", ["shuffle", "jepax"])
def test_shuffle_is_validated_on_its_own_pairing(smoke_corpus, tmp_path, monkeypatch, arm):
    """Regression: shuffle's validation used the true pairing, so its val curve was not its
    training objective. Both splits are now deranged (with the run's seed) for shuffle only."""
    import jepax.train
    from jepax.cli import main as jepax_main

    seen = {}

    def fake_train(cfg, train_ds, val_ds):
        seen.update(train=train_ds, val=val_ds)
        return tmp_path

    monkeypatch.setattr(jepax.train, "train", fake_train)
    jepax_main(
        [
            "train",
            f"arm={arm}",
            f"data={smoke_corpus}",
            "preset=smoke",
            f"out={tmp_path / 'r'}",
            "seed=4",
        ]
    )
    if arm == "shuffle":
        assert seen["train"].partner is not None and seen["val"].partner is not None
        eligible = seen["val"].partner >= 0
        assert (seen["val"].partner[eligible] != np.flatnonzero(eligible)).all()  # no fixed point
    else:
        assert seen["train"].partner is None and seen["val"].partner is None
