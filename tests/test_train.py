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

from jepax.identity import git_commit
from jepax.models.lewm_interop import load_lewm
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
from jepax.train import JepaxModule, compose_config, train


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


def test_tiny_budget_is_the_measured_one_and_an_epoch_override_replaces_it():
    """The tiny preset trains the budget the batch-32 sweep and the demo runs chose (README);
    ``train.epochs=N`` on the command line is an epoch budget, not outranked by the preset's
    steps, through both composition paths (the CLI's and the library's)."""
    from jepax.cli import compose

    for make in (lambda o: compose_config("tiny", o).train, lambda o: compose("train", o).train):
        base = ["preset=tiny", "arm=visual"]
        assert (make(base).steps, make(base).batch_size) == (2736, 32)
        by_epochs = make([*base, "train.epochs=5"])
        assert (by_epochs.steps, by_epochs.epochs) == (None, 5)
        both = make([*base, "train.epochs=5", "train.steps=100"])
        assert (both.steps, both.epochs) == (100, 5)
        assert make([*base, "train.steps=77"]).steps == 77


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
    # Validation at val_points evenly spread steps (smoke: 2 steps, so each step).
    assert [r["step"] for r in _rows(run, "val")] == [1, 2]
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
    sd = restored.system.deployed().state_dict()  # deploy/ is the swm layout: installed names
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


def test_step_budget_stops_mid_epoch_and_records_the_training(tmp_path):
    """train.steps replaces epochs: 16 windows at batch 8 are 2 steps an epoch, so 3 steps end
    in the middle of the second epoch; the schedule spans exactly 3 steps."""
    run = train(
        _cfg(tmp_path / "r", "train.steps=3", "train.val_points=3"),
        SyntheticWindows(16, 32, 3, seed=0),
        SyntheticWindows(8, 32, 3, seed=1),
    )
    assert [r["step"] for r in _rows(run)] == [1, 2, 3]
    assert [r["step"] for r in _rows(run, "val")] == [1, 2, 3]
    assert _rows(run)[-1]["lr"] == pytest.approx(0.0, abs=1e-12)  # cosine reached its end
    rec = json.loads((run / "meta.json").read_text())["training"]
    assert rec["steps"] == rec["budget_steps"] == 3 and rec["finished"] is True
    assert rec["converged"] is None and rec["points"] == 3  # < min_points: no verdict
    assert (run / "loss_curve.png").is_file()
    deploy = json.loads((run / "deploy" / "config.json").read_text())["jepax"]
    assert deploy["step"] == 3 and deploy["budget_steps"] == 3 and deploy["finished"] is True


def test_partial_run_is_recorded_as_unfinished(tmp_path):
    run = train(
        _cfg(tmp_path / "r", "train.epochs=3", "train.stop_after_epochs=1"),
        SyntheticWindows(16, 32, 3, seed=0),
        SyntheticWindows(8, 32, 3, seed=1),
    )
    rec = json.loads((run / "meta.json").read_text())["training"]
    assert (rec["steps"], rec["budget_steps"], rec["finished"]) == (2, 6, False)
    assert rec["converged"] is None


def test_validation_does_not_change_the_training_trajectory(tmp_path):
    """Validating (BatchNorm on batch statistics, SIGReg counter restored) must leave training
    bit-identical: the same run with 1 or 4 validation points logs the same training rows."""
    runs = [
        train(
            _cfg(tmp_path / f"v{p}", "arm=jepax", "train.steps=4", f"train.val_points={p}"),
            SyntheticWindows(16, 32, 3, seed=0),
            SyntheticWindows(8, 32, 3, seed=1),
        )
        for p in (1, 4)
    ]
    a, b = (_rows(r) for r in runs)
    assert a == b
    assert len(_rows(runs[0], "val")) == 1 and len(_rows(runs[1], "val")) == 4


def test_validation_mode_uses_batch_statistics_and_keeps_running_ones():
    from jepax.train import _validation_mode

    cfg = compose_config("smoke", ["arm=jepax"])
    module = JepaxModule(cfg)
    system = module.system
    bns = [m for m in system.modules() if isinstance(m, torch.nn.BatchNorm1d)]
    assert bns
    for m in bns:  # running statistics far from any batch's
        m.running_mean.fill_(100.0)
        m.running_var.fill_(1e-4)
    before = {k: v.clone() for k, v in system.state_dict().items()}
    batch = default_collate([SyntheticWindows(8, 32, 3, seed=0)[i] for i in range(8)])
    system.train()
    with _validation_mode(system):
        terms = compute_terms(system, batch)
        assert not any(m.training for m in system.modules() if isinstance(m, torch.nn.Dropout))
    assert system.training
    after = system.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)  # nothing moved
    for m in bns:  # the validation loss does not depend on the running statistics at all
        m.reset_running_stats()
    with _validation_mode(system):
        again = compute_terms(system, batch)
    assert all(torch.equal(terms[k], again[k]) for k in terms)
    system.eval()  # ... whereas eval mode does
    with torch.no_grad():
        eval_terms = compute_terms(system, batch)
    assert not torch.allclose(eval_terms["pred_o2o"], terms["pred_o2o"])


def test_a_snapshot_is_the_model_of_its_step_and_changes_nothing(tmp_path):
    """train.snapshots=[0.5] of a 4-step budget keeps the deployed model of step 2: the same
    weights as the deploy/ of the same run stopped after its first epoch (2 steps), and the
    training rows are those of a run without snapshots."""
    data = SyntheticWindows(16, 32, 3, seed=0), SyntheticWindows(8, 32, 3, seed=1)
    snap = train(_cfg(tmp_path / "s", "train.steps=4", "train.snapshots=[0.5]"), *data)
    plain = train(_cfg(tmp_path / "p", "train.steps=4"), *data)
    half = train(_cfg(tmp_path / "h", "train.steps=4", "train.stop_after_epochs=1"), *data)
    folder = snap / "snapshots" / "step-000002"
    assert sorted(p.name for p in (snap / "snapshots").iterdir()) == ["step-000002"]
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "weights.pt"]
    info = json.loads((folder / "config.json").read_text())["jepax"]
    assert (info["step"], info["budget_steps"], info["fraction"]) == (2, 4, 0.5)
    a = torch.load(folder / "weights.pt")
    b = torch.load(half / "deploy" / "weights.pt")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    final = torch.load(snap / "deploy" / "weights.pt")
    assert any(not torch.equal(a[k], final[k]) for k in a)
    assert _rows(snap) == _rows(plain)
    assert load_lewm(folder).cfg.embed_dim == load_lewm(snap / "deploy").cfg.embed_dim


def test_a_cooled_snapshot_is_the_annealed_branch_of_its_step_and_changes_nothing(tmp_path):
    """train.snapshot_cooldown: the snapshot of step 2 is the run's state at step 2 (weights and
    AdamW moments, as its checkpoint holds them) trained 2 more steps with the learning rate
    falling linearly to zero; the run itself trains exactly as one without snapshots."""
    from jepax.train import cooldown_branch, cooldown_lrs, cooldown_seed

    data = SyntheticWindows(16, 32, 3, seed=0), SyntheticWindows(8, 32, 3, seed=1)
    args = ("arm=jepax", "train.steps=4")
    cooled = train(
        _cfg(tmp_path / "c", *args, "train.snapshots=[0.5]", "train.snapshot_cooldown=0.5"), *data
    )
    plain = train(_cfg(tmp_path / "p", *args), *data)
    assert _rows(cooled) == _rows(plain)
    final, final_plain = (torch.load(r / "deploy" / "weights.pt") for r in (cooled, plain))
    assert all(torch.equal(final[k], final_plain[k]) for k in final)

    folder = cooled / "snapshots" / "step-000002"
    info = json.loads((folder / "config.json").read_text())["jepax"]
    assert (info["step"], info["cooldown_steps"], info["trained_steps"]) == (2, 2, 4)
    snap = torch.load(folder / "weights.pt")
    # The same branch rebuilt from the checkpoint of a run stopped at step 2.
    half = train(_cfg(tmp_path / "h", *args, "train.stop_after_epochs=1"), *data)
    ckpt = torch.load(half / "ckpt" / "last.ckpt", weights_only=False)
    assert ckpt["global_step"] == 2
    module = JepaxModule.load_from_checkpoint(half / "ckpt" / "last.ckpt")
    state = ckpt["optimizer_states"][0]
    lr = state["param_groups"][0]["lr"]
    assert info["cooldown_lr"] == pytest.approx(lr)
    before = {k: v.clone() for k, v in module.system.state_dict().items()}
    branch = cooldown_branch(
        module.system,
        state,
        data[0],
        steps=2,
        lr=lr,
        batch_size=module.cfg.train.batch_size,
        weights=module.weights,
        seed=cooldown_seed(0, 2),
    )
    expected = branch.deployed().state_dict()
    assert snap.keys() == expected.keys()
    assert all(torch.allclose(snap[k], expected[k], atol=1e-6) for k in snap)
    raw = torch.load(half / "deploy" / "weights.pt")  # the un-annealed model of step 2
    assert any(not torch.allclose(snap[k], raw[k]) for k in snap if snap[k].is_floating_point())
    after = module.system.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)  # the caller's system untouched
    assert cooldown_lrs(1.0, 4) == [1.0, 0.75, 0.5, 0.25]


def test_budget_and_seed_errors_are_clear(tmp_path):
    from jepax.train import resolve_config

    for bad, match in (
        ("train.steps=0", "train.steps must be >= 1"),
        ("train.epochs=0", "train.epochs must be >= 1"),
        ("seed=-1", "seed must be >= 0"),
        ("train.snapshots=[1.0]", "fractions of the budget in"),
        ("train.snapshot_cooldown=1.0", "snapshot_cooldown is a fraction of the budget"),
    ):
        with pytest.raises(ValueError, match=match):
            resolve_config(_cfg(tmp_path, bad))


def _tensorboard_scalars(run_dir: Path, tag: str) -> list[tuple[int, float]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir / "tensorboard"), size_guidance={"scalars": 0})
    acc.Reload()
    return [(e.step, e.value) for e in acc.Scalars(tag)]


def test_tensorboard_and_csv_mirror_metrics_jsonl_across_a_resume(tmp_path):
    """The Lightning loggers show exactly metrics.jsonl's rows, also after a resume (rows past
    the last checkpoint dropped, none duplicated)."""
    import csv

    pytest.importorskip("tensorboard")
    ds, val = SyntheticWindows(24, 32, 3, seed=0), SyntheticWindows(8, 32, 3, seed=1)
    run = tmp_path / "run"
    train(_cfg(run, "arm=jepax", "train.epochs=2", "train.stop_after_epochs=1"), ds, val)
    train(_cfg(run, "arm=jepax", "train.epochs=2"), ds, val)
    rows, vals = _rows(run), _rows(run, "val")
    with open(run / "csv" / "metrics.csv") as f:
        table = list(csv.DictReader(f))
    train_csv = [r for r in table if r["train/loss"]]
    assert [int(r["step"]) for r in train_csv] == [r["step"] for r in rows]
    assert [float(r["train/pred_o2o"]) for r in train_csv] == pytest.approx(
        [r["loss/pred_o2o"] for r in rows]
    )
    tb = _tensorboard_scalars(run, "val/loss")
    assert [s for s, _ in tb] == [r["step"] for r in vals]
    assert [v for _, v in tb] == pytest.approx([r["loss"] for r in vals], rel=1e-6)
    assert [s for s, _ in _tensorboard_scalars(run, "lr")] == [r["step"] for r in rows]


def test_logger_none_writes_only_metrics_jsonl(tmp_path):
    run = train(
        _cfg(tmp_path / "run", "train.epochs=1", "train.logger=none"),
        SyntheticWindows(8, 32, 3, seed=0),
    )
    assert not (run / "tensorboard").exists() and not (run / "csv").exists()
    assert _rows(run)
    with pytest.raises(ValueError, match="train.logger must be one of tensorboard, wandb"):
        train(_cfg(tmp_path / "x", "train.logger=mlflow"), SyntheticWindows(8, 32, 3, seed=0))


def test_compile_and_fused_adamw_follow_the_eager_trajectory(tmp_path):
    """`train.compile=true` (aot_eager here: the same graph capture as inductor, no code
    generation) and `train.optimizer_kernel=fused` train what the eager foreach run trains, to
    float tolerance, and the compiled run's checkpoint and deploy/ keep the eager names."""
    data = SyntheticWindows(16, 32, 3, seed=0), SyntheticWindows(8, 32, 3, seed=1)
    base = ["arm=jepax", "train.steps=3", "train.val_points=1"]
    eager = train(_cfg(tmp_path / "eager", *base, "train.optimizer_kernel=foreach"), *data)
    fast = train(
        _cfg(
            tmp_path / "fast",
            *base,
            "train.compile=true",
            "train.compile_backend=aot_eager",
            "train.optimizer_kernel=fused",
        ),
        *data,
    )
    a, b = _rows(eager), _rows(fast)
    assert [r["step"] for r in a] == [r["step"] for r in b] == [1, 2, 3]
    for ra, rb in zip(a, b, strict=True):
        for k in ra:
            if k.startswith("loss"):
                assert rb[k] == pytest.approx(ra[k], rel=1e-4, abs=1e-5), k
    wa = torch.load(eager / "deploy" / "weights.pt", weights_only=True)
    wb = torch.load(fast / "deploy" / "weights.pt", weights_only=True)
    assert list(wa) == list(wb)
    # Adam normalises each update to ~lr: where a gradient is ~0, rounding can flip an
    # update's sign, so a weight may differ by up to a few lr (1e-3 here) after 3 steps.
    for k in wa:
        torch.testing.assert_close(wb[k], wa[k], rtol=0, atol=3e-3)
    ka = torch.load(eager / "ckpt" / "last.ckpt", weights_only=False)["state_dict"]
    kb = torch.load(fast / "ckpt" / "last.ckpt", weights_only=False)["state_dict"]
    assert list(ka) == list(kb)


def test_unknown_optimizer_kernel_is_refused(tmp_path):
    with pytest.raises(ValueError, match="train.optimizer_kernel must be one of auto, fused"):
        train(
            _cfg(tmp_path / "k", "train.steps=1", "train.optimizer_kernel=turbo"),
            SyntheticWindows(16, 32, 3, seed=0),
        )
