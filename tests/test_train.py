"""Training: every arm through `train`, run-dir layout, determinism, exact resume, overfit, NaN."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from torch.utils.data import Dataset, default_collate

from jepax.models.lewm_interop import load_lewm, to_legacy_layout
from jepax.models.world_model import VisualWorldModel
from jepax.objectives import (
    ARMS,
    LossConfig,
    NonFiniteLossError,
    TrainingSystem,
    combine,
    compute_terms,
    count_parameters,
    loss_weights,
)
from jepax.testing import SyntheticWindows
from jepax.train import JepaxModule, compose_config, git_commit, train


def _cfg(out: Path, *overrides: str):
    return compose_config("smoke", [f"out={out}", *overrides])


def _rows(run_dir: Path, split: str = "train") -> list[dict]:
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [r for r in rows if r["split"] == split]


def test_presets_change_sizes_and_paper_preset_is_the_papers():
    paper = compose_config("paper")
    m, t = paper.model, paper.train
    assert (m.vision.image_size, m.vision.patch_size, m.vision.hidden_size) == (224, 14, 192)
    assert (m.embed_dim, m.history) == (192, 3)
    p = m.predictor
    assert (p.depth, p.heads, p.dim_head, p.mlp_dim, p.dropout) == (6, 16, 64, 2048, 0.1)
    ph = m.physical
    assert (ph.depth, ph.heads, ph.width, ph.ffn_dim) == (3, 4, 192, 256)
    assert (t.batch_size, t.epochs, t.precision, t.grad_clip) == (256, 40, "auto", 1.0)
    assert (t.optim.lr, t.optim.weight_decay) == (7e-5, 1e-3)
    assert (t.loss.beta, t.loss.sigreg_knots, t.loss.sigreg_num_proj) == (0.09, 17, 1024)
    tiny = compose_config("tiny", ["arm=jepax"])
    assert tiny.model.vision.image_size == 64 and tiny.arm == "jepax" and tiny.preset == "tiny"
    assert compose_config("paper", ["preset=smoke"]).model.embed_dim == 32


@pytest.mark.parametrize("arm", sorted(ARMS))
def test_every_arm_trains_and_writes_a_complete_run_dir(tmp_path, arm):
    run = train(
        _cfg(tmp_path / arm, f"arm={arm}", "train.epochs=1"),
        SyntheticWindows(16, 32, 3, seed=0),
        SyntheticWindows(8, 32, 3, seed=1),
    )
    for f in (
        "config.yaml",
        "meta.json",
        "metrics.jsonl",
        "ckpt/last.ckpt",
        "deploy/weights.pt",
        "deploy/config.json",
    ):
        assert (run / f).is_file(), f
    rows = _rows(run)
    assert [r["step"] for r in rows] == [1, 2]
    for r in rows:
        assert {k[len("loss/") :] for k in r if k.startswith("loss/")} == set(ARMS[arm].terms)
    assert len(_rows(run, "val")) == 1
    meta = json.loads((run / "meta.json").read_text())
    assert meta["seed"] == 0 and meta["arm"] == arm and meta["git_commit"] == git_commit()
    deployed = load_lewm(run / "deploy")
    assert count_parameters(deployed) == count_parameters(VisualWorldModel(deployed.cfg))


def test_two_runs_with_one_seed_are_identical(tmp_path):
    ds = SyntheticWindows(24, 32, 3, seed=0)
    a = train(_cfg(tmp_path / "a", "arm=jepax"), ds)
    b = train(_cfg(tmp_path / "b", "arm=jepax"), ds)
    assert _rows(a) == _rows(b) and len(_rows(a)) == 6
    c = train(_cfg(tmp_path / "c", "arm=jepax", "seed=1"), ds)
    assert _rows(c) != _rows(a)


def test_resume_equals_an_uninterrupted_run(tmp_path):
    ds, val = SyntheticWindows(24, 32, 3, seed=0), SyntheticWindows(8, 32, 3, seed=1)
    full = train(_cfg(tmp_path / "full", "arm=jepax", "train.epochs=3"), ds, val)
    part = tmp_path / "part"
    train(_cfg(part, "arm=jepax", "train.epochs=3", "train.stop_after_epochs=1"), ds, val)
    assert [r["epoch"] for r in _rows(part)] == [0, 0, 0]
    train(_cfg(part, "arm=jepax", "train.epochs=3"), ds, val)
    assert _rows(part) == _rows(full)
    assert _rows(part, "val") == _rows(full, "val")
    w_full = torch.load(full / "deploy" / "weights.pt", weights_only=True)
    w_part = torch.load(part / "deploy" / "weights.pt", weights_only=True)
    assert all(torch.equal(w_full[k], w_part[k]) for k in w_full)
    restored = JepaxModule.load_from_checkpoint(part / "ckpt" / "last.ckpt", map_location="cpu")
    sd = to_legacy_layout(restored.system.deployed().state_dict())
    assert all(torch.equal(sd[k], w_full[k]) for k in w_full)
    assert [s["resume"] for s in json.loads((part / "meta.json").read_text())["started"]] == [
        False,
        True,
    ]


def test_tiny_overfit_on_one_batch():
    cfg = compose_config("smoke")
    torch.manual_seed(0)
    system = TrainingSystem(cfg.model, LossConfig(sigreg_num_proj=32), "jepax")
    ds = SyntheticWindows(8, 32, 3, seed=0)
    batch = default_collate([ds[i] for i in range(8)])
    weights = loss_weights("jepax", LossConfig())
    opt = torch.optim.AdamW(system.parameters(), lr=1e-3)
    history = []
    for _ in range(120):
        terms = compute_terms(system, batch)
        loss = combine(terms, weights)
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append((loss.item(), terms["pred_o2o"].item()))
    (l0, p0), (l1, p1) = history[0], history[-1]
    assert p1 < p0 / 20, history[::20]
    assert l1 < l0 / 4, history[::20]


class _NaNWindows(Dataset):
    def __init__(self):
        self.ds = SyntheticWindows(16, 32, 3, seed=0)

    def __len__(self):
        return len(self.ds)

    def __getitem__(self, i):
        item = dict(self.ds[i])
        item["ee_token"] = item["ee_token"].clone().fill_(float("nan"))
        return item


def test_nan_loss_stops_training_naming_the_term(tmp_path):
    with pytest.raises(NonFiniteLossError, match=r"sigreg_s.*arm=jepax train step=0"):
        train(_cfg(tmp_path / "nan", "arm=jepax"), _NaNWindows())


@pytest.mark.slow
def test_ddp_two_gloo_processes(tmp_path):
    """`train.devices=2` on CPU: Lightning DDP (gloo), the same entry point as multi-GPU."""
    script = tmp_path / "ddp_run.py"
    script.write_text(
        textwrap.dedent(f"""
        import torch
        torch.set_num_threads(1)
        from jepax.testing import SyntheticWindows
        from jepax.train import compose_config, train
        cfg = compose_config("smoke", ["arm=jepax", "out={tmp_path / "run"}",
                                       "train.accelerator=cpu", "train.devices=2",
                                       "train.strategy=ddp", "train.epochs=2"])
        if __name__ == "__main__":
            train(cfg, SyntheticWindows(32, 32, 3), SyntheticWindows(8, 32, 3, seed=1))
    """)
    )
    proc = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=600, cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    run = tmp_path / "run"
    rows = _rows(run)
    # 32 windows, global batch 8 over 2 ranks -> 4 steps per epoch, one row per step (rank 0).
    assert [r["step"] for r in rows] == list(range(1, 9))
    assert all(torch.isfinite(torch.tensor(r["loss"])) for r in rows)
    assert (run / "ckpt" / "last.ckpt").is_file() and (run / "deploy" / "weights.pt").is_file()
    load_lewm(run / "deploy")
