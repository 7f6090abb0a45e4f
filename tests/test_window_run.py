"""``train.window_run=k``: batches of runs of k consecutive windows, each distinct frame encoded
once (``jepax.data.runs``, ``VisualWorldModel.encode_gathered``)."""

import copy
import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from torch.utils.data import DataLoader, DistributedSampler, default_collate

from jepax.cli import main
from jepax.data.runs import RunPlan, as_windows, run_batch
from jepax.data.windows import WindowDataset
from jepax.objectives import TrainingSystem, compute_terms
from jepax.testing import SyntheticWindows
from jepax.train import (
    WindowDataModule,
    compose_config,
    cooldown_batches,
    cooldown_seed,
    resolve_config,
)


def _cfg(*overrides):
    return resolve_config(compose_config("smoke", list(overrides)))


def _dataset(corpus, partner_seed=None):
    return WindowDataset(corpus, "train", history=_cfg().model.history, partner_seed=partner_seed)


def _module(cfg, ds):
    dm = WindowDataModule(ds, None, cfg)
    dm.trainer = SimpleNamespace(world_size=1, global_rank=0)
    return dm


def _episode_lengths(ds):
    return {int(ds.episode_ids[j]): ep["length"] for j, ep in enumerate(ds.ep)}


@pytest.mark.parametrize("partner_seed", [None, 3])
def test_run_batch_is_the_collated_windows(smoke_corpus, partner_seed):
    """Gathered back, a run batch is exactly default_collate of its windows (the partner
    columns of the shuffle arm included), with k + H frames per run instead of k x T."""
    ds = _dataset(smoke_corpus, partner_seed)
    plan = RunPlan(ds.index, batch=8, k=4, seed=0)
    runs = plan.batch_runs(0, 0)
    batch = run_batch(ds, runs)
    ids = np.concatenate(runs)
    ref = default_collate([ds[int(i)] for i in ids])
    got = as_windows(batch)
    assert set(got) == set(ref)
    for key in ref:
        assert torch.equal(got[key], ref[key]), key
    assert len(batch["frames"]) == sum(len(r) + ds.history for r in runs) < len(ids) * ds.T
    assert "pixels" not in batch and batch["frame_index"].shape == (8, ds.T)


def _close(grads_a, grads_b, tol=5e-5):
    """Equal up to float32 rounding, over all the tensors at once: the k-run backward sums a
    shared frame's k upstream gradients before the ViT, the window batch after it (measured:
    <= 1e-5 of the largest entry; a per-tensor relative test fails on gradients that are
    exactly zero in exact arithmetic, such as the attention's key bias)."""
    a = torch.cat([g.reshape(-1) for g in grads_a])
    b = torch.cat([g.reshape(-1) for g in grads_b])
    return bool((a - b).abs().max() <= tol * b.abs().max())


def _latents_and_grads(system, batch, seed=0):
    torch.manual_seed(seed)  # the predictor's dropout masks
    terms, lat = compute_terms(system, batch, return_latents=True)
    pred = sum(v for k, v in terms.items() if k.startswith("pred_"))
    enc = [p for p in system.wm.encoder.parameters() if p.requires_grad]
    g_pred = torch.autograd.grad(pred, enc, retain_graph=True)
    total = sum(terms.values())
    g_all = torch.autograd.grad(total, list(system.parameters()), allow_unused=True)
    return terms, lat, g_pred, g_all


@pytest.mark.parametrize("arm", ["visual", "jepax"])
def test_runs_encode_each_frame_once_with_the_same_terms_and_gradients(smoke_corpus, arm):
    """Same windows, train mode (dropout on, BatchNorm on batch statistics): the k-run batch
    gives the per-window batch's latents, every loss term and every gradient (of the
    prediction terms on the encoder, of the total on every parameter), while the ViT sees only
    the distinct frames; SIGReg is computed on the gathered (T, B, D) latents, each row's B
    samples distinct frames."""
    cfg = _cfg(f"arm={arm}")
    ds = _dataset(smoke_corpus)
    plan = RunPlan(ds.index, batch=8, k=4, seed=1)
    runs = plan.batch_runs(0, 0)
    batch = run_batch(ds, runs)
    windows = as_windows(batch)
    torch.manual_seed(0)
    system = TrainingSystem(cfg.model, OmegaConf.to_object(cfg.train.loss), arm, seed=0).train()
    twin = copy.deepcopy(system)  # same weights and the same SIGReg call counter

    seen = []
    hook = system.wm.encoder.register_forward_hook(
        lambda m, args, kwargs, out: seen.append(kwargs["pixel_values"].shape[0]),
        with_kwargs=True,
    )
    t_run, lat_run, gp_run, ga_run = _latents_and_grads(system, batch)
    hook.remove()
    t_win, lat_win, gp_win, ga_win = _latents_and_grads(twin, windows)

    F = len(batch["frames"])
    assert seen == [F] and F == 8 + ds.history * len(runs) < 8 * ds.T
    assert set(t_run) == set(t_win)
    for k in t_run:
        assert torch.allclose(t_run[k], t_win[k], rtol=1e-5, atol=1e-6), k
    for k in lat_run:
        assert torch.allclose(lat_run[k], lat_win[k], rtol=1e-5, atol=1e-6), k
    assert _close(gp_run, gp_win)
    assert [a is None for a in ga_run] == [b is None for b in ga_win]
    assert _close([a for a in ga_run if a is not None], [b for b in ga_win if b is not None])
    # SIGReg: per time row over the B windows, and those B frames are distinct frames.
    idx = batch["frame_index"]
    assert all(len(torch.unique(idx[:, t])) == len(idx) for t in range(ds.T))
    assert torch.allclose(t_run["sigreg_o"], t_win["sigreg_o"], rtol=1e-5, atol=1e-6)


def test_k1_is_the_per_window_loader(smoke_corpus):
    """train.window_run=1 is the per-window loader (DistributedSampler over the windows): the
    same batches, tensor for tensor."""
    cfg = _cfg("train.window_run=1", "seed=5")
    ds = _dataset(smoke_corpus)
    loader = _module(cfg, ds).train_dataloader()
    sampler = DistributedSampler(ds, num_replicas=1, rank=0, shuffle=True, seed=5, drop_last=True)
    per_window = DataLoader(
        ds,
        batch_size=cfg.train.batch_size,
        sampler=sampler,
        drop_last=True,
        generator=torch.Generator().manual_seed(5),
    )
    for epoch in (0, 1):
        loader.sampler.set_epoch(epoch)
        sampler.set_epoch(epoch)
        got, ref = list(loader), list(per_window)
        assert len(got) == len(ref) > 0
        for a, b in zip(got, ref, strict=True):
            assert a.keys() == b.keys()
            assert all(torch.equal(a[k], b[k]) for k in a)


def test_runs_stay_inside_episodes_and_are_valid_windows(smoke_corpus):
    cfg = _cfg("train.window_run=4", "seed=2")
    ds = _dataset(smoke_corpus)
    lengths = _episode_lengths(ds)
    loader = _module(cfg, ds).train_dataloader()
    valid = {(int(ds.episode_ids[j]), int(r)) for j, r in ds.index}
    for epoch in (0, 1):
        loader.sampler.set_epoch(epoch)
        batches = list(loader)
        assert len(batches) == len(ds) // cfg.train.batch_size
        for b in batches:
            B = len(b["episode"])
            assert B == cfg.train.batch_size
            windows = as_windows(b)
            for i in range(B):
                ep, row = int(b["episode"][i]), int(b["row"][i])
                assert (ep, row) in valid and row + ds.T <= lengths[ep]
                ref = ds[
                    int(
                        np.flatnonzero(
                            (ds.episode_ids[ds.index[:, 0]] == ep) & (ds.index[:, 1] == row)
                        )[0]
                    )
                ]
                assert torch.equal(windows["pixels"][i], ref["pixels"])
    plan = RunPlan(ds.index, cfg.train.batch_size, 4, seed=2)
    for n in range(plan.num_batches):
        for run in plan.batch_runs(0, n):
            assert len(set(ds.index[run, 0])) == 1 and (np.diff(ds.index[run, 1]) == 1).all()
            assert 1 <= len(run) <= 4


def test_run_rule_on_short_episodes():
    """Episodes of 3, 8 and 5 windows, k = 4: runs [3], [4, 4], [4, 1]; every window once per
    epoch before the tail cut; a run is split only at a batch boundary after a shorter run."""
    index = np.concatenate(
        [np.stack([np.full(n, j), np.arange(n)], 1) for j, n in enumerate((3, 8, 5))]
    )
    plan = RunPlan(index, batch=4, k=4, seed=0)
    assert [len(r) for r in plan.runs] == [3, 4, 4, 4, 1]
    for epoch in range(5):
        ids, _ = plan.order(epoch)
        assert sorted(ids.tolist()) == list(range(16))
        seen = []
        for n in range(plan.num_batches):
            runs = plan.batch_runs(epoch, n)
            assert sum(map(len, runs)) == 4
            for run in runs:
                assert len(set(index[run, 0])) == 1 and (np.diff(index[run, 1]) == 1).all()
            seen += np.concatenate(runs).tolist()
        assert seen == ids[: 4 * plan.num_batches].tolist()
    aligned = RunPlan(index[3:11], batch=8, k=4, seed=0)  # one episode of 8: never split
    assert all(len(r) == 4 for n in range(1) for r in aligned.batch_runs(0, n))


def test_batch_not_a_multiple_of_k_is_refused_at_config_time():
    with pytest.raises(
        ValueError,
        match=r"^train.batch_size=8 must be a multiple of "
        r"train.window_run=3$",
    ):
        _cfg("train.window_run=3")
    with pytest.raises(ValueError, match="train.loader=windows"):
        _cfg("train.window_run=2", "train.loader=segments")
    with pytest.raises(ValueError, match="train.window_run must be >= 1"):
        _cfg("train.window_run=0")
    assert _cfg("train.window_run=4").train.window_run == 4
    # The snapshot cooldown (the demo's and the sweep's) draws runs of k too: accepted.
    cooled = _cfg("train.window_run=4", "train.snapshots=[0.4]", "train.snapshot_cooldown=0.1")
    assert (cooled.train.window_run, cooled.train.snapshot_cooldown) == (4, 0.1)


def test_train_with_window_runs_end_to_end(smoke_corpus, tmp_path):
    out = tmp_path / "run"
    main(
        [
            "train",
            "arm=shuffle",
            f"data={smoke_corpus}",
            "preset=smoke",
            f"out={out}",
            "train.epochs=1",
            "train.window_run=2",
        ]
    )
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    train_rows = [r for r in rows if r["split"] == "train"]
    assert train_rows and all(np.isfinite(r["loss"]) for r in train_rows)
    assert any(r["split"] == "val" for r in rows)
    assert (out / "deploy" / "weights.pt").exists() and (out / "ckpt" / "last.ckpt").exists()
    assert OmegaConf.load(out / "config.yaml").train.window_run == 2


def _equal_batches(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("k", [2, 4])
def test_the_cooldown_branch_draws_runs_of_k_from_its_own_plan(smoke_corpus, k):
    """At k > 1 the cooldown branch's batches are the run loader's, from a run plan seeded with
    the branch's seed: epoch 0's batches, then epoch 1's, each B/k runs of k consecutive windows
    of one episode (the frame_index rows of a run one frame apart), k + H frames per run."""
    ds = _dataset(smoke_corpus)
    B, seed = 64, cooldown_seed(0, 3)  # a few batches an epoch: the test crosses two epochs
    plan = RunPlan(ds.index, B, k, seed)
    assert 0 < plan.num_batches < 8
    batches = cooldown_batches(ds, B, seed, window_run=k)
    expected = [(e, n) for e in (0, 1) for n in range(plan.num_batches)] + [(2, 0)]
    for epoch, n in expected:
        got = next(batches)
        runs = plan.batch_runs(epoch, n)
        assert _equal_batches(got, run_batch(ds, runs)), (epoch, n)
        assert "pixels" not in got and got["frame_index"].shape == (B, ds.T)
        assert len(got["frames"]) == sum(len(r) + ds.history for r in runs) < B * ds.T
        rows, first = got["frame_index"], 0
        for run in runs:
            assert len(set(ds.index[run, 0])) == 1 and (np.diff(ds.index[run, 1]) == 1).all()
            block = rows[first : first + len(run)]
            assert torch.equal(block - block[:1], torch.arange(len(run))[:, None].expand_as(block))
            assert (block[:, 1:] - block[:, :-1] == 1).all()
            first += len(run)
    # Its own seed: another step's branch draws other batches.
    other = next(cooldown_batches(ds, B, cooldown_seed(0, 4), window_run=k))
    assert not torch.equal(other["row"], run_batch(ds, plan.batch_runs(0, 0))["row"])
    with pytest.raises(ValueError, match="WindowDataset"):
        cooldown_batches(SyntheticWindows(16, 32, 3, seed=0), 8, seed, window_run=k)


@pytest.mark.parametrize("windows", ["corpus", "synthetic"])
def test_the_k1_cooldown_branch_draws_the_shuffled_windows_as_before(smoke_corpus, windows):
    """k = 1: the branch's batches are those of the loader it always drew from (shuffle=True,
    drop_last=True, its own generator seeded with the branch's seed, iterated again when used
    up), tensor for tensor over several passes."""
    ds = _dataset(smoke_corpus) if windows == "corpus" else SyntheticWindows(20, 32, 3, seed=0)
    B, seed = 8, cooldown_seed(2, 5)
    reference = DataLoader(
        ds,
        batch_size=B,
        shuffle=True,
        drop_last=True,
        generator=torch.Generator().manual_seed(seed),
    )
    expected = [b for _ in range(3) for b in reference]
    assert len(expected) >= 6
    batches = cooldown_batches(ds, B, seed)
    for ref in expected:
        got = next(batches)
        assert "frame_index" not in got and _equal_batches(got, ref)
    with pytest.raises(ValueError, match="fewer than a batch of 32"):
        cooldown_batches(SyntheticWindows(16, 32, 3, seed=0), 32, seed)


def test_train_with_window_runs_and_a_snapshot_cooldown(smoke_corpus, tmp_path, monkeypatch):
    """train.window_run=2 with train.snapshot_cooldown: the run finishes and writes its
    annealed snapshot, whose branch trained on runs of 2 (the batches of
    ``cooldown_batches`` with the branch's seed)."""
    import jepax.train.snapshots as snapshots

    seen = []

    def recording(system, batch, *args, **kwargs):
        seen.append({k: v.clone() for k, v in batch.items()})
        return compute_terms(system, batch, *args, **kwargs)

    monkeypatch.setattr(snapshots, "compute_terms", recording)  # the branch's, not the run's
    out = tmp_path / "run"
    args = [f"data={smoke_corpus}", "preset=smoke", f"out={out}", "seed=1"]
    main(
        [
            "train",
            "arm=jepax",
            *args,
            "train.steps=4",
            "train.window_run=2",
            "train.snapshots=[0.5]",
            "train.snapshot_cooldown=0.5",
        ]
    )
    folder = out / "snapshots" / "step-000002"
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "weights.pt"]
    info = json.loads((folder / "config.json").read_text())["jepax"]
    assert (info["step"], info["cooldown_steps"], info["trained_steps"]) == (2, 2, 4)
    assert json.loads((out / "meta.json").read_text())["training"]["finished"]
    assert OmegaConf.load(out / "config.yaml").train.window_run == 2
    assert len(seen) == 2
    expected = cooldown_batches(_dataset(smoke_corpus), 8, cooldown_seed(1, 2), window_run=2)
    for got in seen:
        ref = next(expected)
        assert _equal_batches(got, ref)
        idx = got["frame_index"]
        assert (idx[1::2] - idx[0::2] == 1).all()  # each pair of rows: one run of 2
