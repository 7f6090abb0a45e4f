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
    import jepax.train.trainer
    from jepax.cli import main as jepax_main

    seen = {}

    def fake_train(cfg, train_ds, val_ds, **_):
        seen.update(train=train_ds, val=val_ds)
        return tmp_path

    monkeypatch.setattr(jepax.train.trainer, "train", fake_train)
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


@pytest.fixture()
def finished_run(smoke_corpus, tmp_path):
    out = tmp_path / "run"
    main(
        [
            "train",
            "arm=visual",
            f"data={smoke_corpus}",
            "preset=smoke",
            f"out={out}",
            "train.steps=2",
        ]
    )
    return out


def _train_visual(data, out, *extra):
    """`jepax train` of the visual arm for 2 steps at the smoke preset."""
    main(
        [
            "train",
            "arm=visual",
            f"data={data}",
            "preset=smoke",
            f"out={out}",
            "train.steps=2",
            *extra,
        ]
    )


def _snapshot(run):
    return {
        p.name: p.read_bytes()
        for p in (run / "config.yaml", run / "meta.json", run / "metrics.jsonl")
    }


@pytest.mark.parametrize(
    ("override", "named"),
    [
        ("arm=jepax", "arm: 'visual' -> 'jepax'"),
        ("seed=3", "seed: 0 -> 3"),
        ("train.optim.lr=0.5", "train.optim.lr"),
        ("model.embed_dim=16", "model.embed_dim"),
    ],
)
def test_a_run_of_another_config_is_refused_before_writing(
    finished_run, smoke_corpus, override, named
):
    before = _snapshot(finished_run)
    with pytest.raises(SystemExit, match="run of another config") as e:
        _train_visual(smoke_corpus, finished_run, override)
    assert named in str(e.value) and "use another out=" in str(e.value)
    assert _snapshot(finished_run) == before


def test_a_run_of_another_corpus_is_refused_and_hardware_keys_are_not(
    finished_run, smoke_corpus, tmp_path
):
    import shutil

    meta = json.loads((finished_run / "meta.json").read_text())
    assert len(meta["corpus_fingerprint"]) == 16
    other = tmp_path / "other"
    shutil.copytree(smoke_corpus, other)
    m = json.loads((other / "manifest.json").read_text())
    m["episodes"][0]["seed"] += 1  # another collection with the same shapes
    (other / "manifest.json").write_text(json.dumps(m))
    before = _snapshot(finished_run)
    with pytest.raises(SystemExit, match="trained on corpus"):
        _train_visual(other, finished_run)
    assert _snapshot(finished_run) == before
    # Settings that do not change the trajectory may differ: the finished run is accepted.
    _train_visual(smoke_corpus, finished_run, "train.val_points=5", "train.progress=true")


def test_evaluation_refuses_a_partial_run_and_warns_on_another_corpus(
    smoke_corpus, tmp_path, capsys
):
    import shutil

    run = tmp_path / "partial"
    main(
        [
            "train",
            "arm=visual",
            f"data={smoke_corpus}",
            "preset=smoke",
            f"out={run}",
            "train.epochs=2",
            "train.stop_after_epochs=1",
        ]
    )
    z = tmp_path / "z.npz"
    with pytest.raises(
        SystemExit, match=r"trained (\d+) of (\d+) steps \(unfinished\).*allow_partial"
    ):
        main(["probe", "latents", f"run={run}", f"data={smoke_corpus}", f"out={z}"])
    assert not z.exists()
    other = tmp_path / "other"
    shutil.copytree(smoke_corpus, other)
    m = json.loads((other / "manifest.json").read_text())
    m["episodes"][0]["seed"] += 1
    (other / "manifest.json").write_text(json.dumps(m))
    capsys.readouterr()
    main(["probe", "latents", f"run={run}", f"data={other}", f"out={z}", "allow_partial=true"])
    err = capsys.readouterr().err
    assert "WARNING" in err and "was trained on corpus" in err and z.is_file()


def test_frame_cache_budget_is_shared_by_the_loader_workers(smoke_corpus, tmp_path, monkeypatch):
    from jepax.data import windows

    asked = []
    original = windows.WindowDataset.__init__

    def recording(self, *args, frame_cache_mb=0, **kwargs):
        asked.append(frame_cache_mb)
        original(self, *args, frame_cache_mb=frame_cache_mb, **kwargs)
        if len(asked) == 2:  # train and val datasets built: enough, stop before training
            raise KeyboardInterrupt

    monkeypatch.setattr(windows.WindowDataset, "__init__", recording)
    argv = ["train", "arm=visual", f"data={smoke_corpus}", "preset=smoke", "train.steps=1"]
    for workers, expected in ((0, 100.0), (4, 25.0)):
        asked.clear()
        with pytest.raises(KeyboardInterrupt):
            main(
                [
                    *argv,
                    f"out={tmp_path / str(workers)}",
                    "train.frame_cache_mb=100",
                    f"train.num_workers={workers}",
                ]
            )
        assert asked == [expected, expected]
