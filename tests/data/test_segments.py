"""The segment loader: the same windows as WindowDataset, each frame read once, exact epochs."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, default_collate

from jepax.data.segments import EpochPlan, GroupBatchSampler, SegmentBatches, cache_groups
from jepax.data.windows import WindowDataset


@pytest.fixture(scope="module")
def ds(smoke_corpus):
    return WindowDataset(smoke_corpus, "train", history=3)


def _batches(ds, plan, workers=0, epoch=0, lanes=4):
    sampler = GroupBatchSampler(plan, lanes=lanes)
    sampler.set_epoch(epoch)
    data = SegmentBatches(ds, plan, cache_groups(lanes, workers))
    loader = DataLoader(data, batch_size=None, sampler=sampler, num_workers=workers)
    return list(loader), list(sampler)


def test_batches_are_windowdataset_windows_each_at_most_once(ds):
    plan = EpochPlan(ds, batch=8, group_batches=2, segment_windows=5, seed=3)
    batches, keys = _batches(ds, plan)
    assert len(batches) == plan.num_groups * 2 == len(ds) // 16 * 2
    seen = []
    for (epoch, g, k), b in zip(keys, batches, strict=True):
        ids = plan.group_windows(epoch, g)[k * 8 : (k + 1) * 8]
        ref = default_collate([ds[int(i)] for i in ids])
        assert b.keys() == ref.keys()
        for key in ref:
            torch.testing.assert_close(b[key], ref[key], rtol=0, atol=0)
        seen.extend(ids.tolist())
    assert len(seen) == len(set(seen))  # no window twice in an epoch
    assert len(ds) - len(seen) < 16  # at most one incomplete group dropped


def test_every_frame_is_read_about_once_per_epoch(ds, monkeypatch):
    plan = EpochPlan(ds, batch=8, group_batches=4, segment_windows=8, seed=0)
    sampler = GroupBatchSampler(plan, lanes=4)
    data = SegmentBatches(ds, plan, cache_groups(4, 0))
    for key in sampler:
        data[key]
    windows = plan.num_groups * plan.group_size
    # A window-by-window reader inflates T = 4 frames per window; segments read each row once,
    # plus the H = 3 rows every piece boundary repeats.
    assert data.rows_read < 1.6 * windows
    assert data.rows_read >= windows


def test_epochs_are_deterministic_and_differ(ds):
    plan = EpochPlan(ds, batch=8, group_batches=2, segment_windows=5, seed=0)
    a, _ = _batches(ds, plan, epoch=1)
    b, _ = _batches(ds, plan, epoch=1)
    c, _ = _batches(ds, plan, epoch=2)
    assert all(torch.equal(x["pixels"], y["pixels"]) for x, y in zip(a, b, strict=True))
    assert not all(torch.equal(x["row"], y["row"]) for x, y in zip(a, c, strict=True))


def test_workers_give_the_same_batches_in_the_same_order(ds):
    plan = EpochPlan(ds, batch=8, group_batches=2, segment_windows=5, seed=0)
    main, _ = _batches(ds, plan, workers=0)
    two, _ = _batches(ds, plan, workers=2)
    assert len(main) == len(two)
    for x, y in zip(main, two, strict=True):
        assert torch.equal(x["episode"], y["episode"]) and torch.equal(x["row"], y["row"])


def test_ranks_get_disjoint_groups_of_equal_number(ds):
    plan = EpochPlan(ds, batch=4, group_batches=1, segment_windows=5, seed=0)
    s0, s1 = GroupBatchSampler(plan, 0, 2), GroupBatchSampler(plan, 1, 2)
    assert {g for _, g, _ in GroupBatchSampler(plan, 0, 1)} >= {g for _, g, _ in s0}
    g0, g1 = {g for _, g, _ in s0}, {g for _, g, _ in s1}
    assert len(s0) == len(s1) and not g0 & g1


def test_too_small_a_split_is_a_clear_error(ds):
    with pytest.raises(ValueError, match="at least one group of 64 x 64"):
        EpochPlan(ds, batch=64, group_batches=64, segment_windows=5, seed=0)


def test_train_with_segments_runs_and_resumes_exactly(smoke_corpus, tmp_path):
    """`jepax train train.loader=segments`: 2 epochs in one go == 1 epoch, stop, resume."""
    from jepax.cli import main

    args = [
        "train",
        "arm=jepax",
        f"data={smoke_corpus}",
        "preset=smoke",
        "train.loader=segments",
        "train.segment_group_batches=2",
        "train.logger=none",
    ]
    main([*args, f"out={tmp_path / 'a'}"])
    main([*args, f"out={tmp_path / 'b'}", "train.stop_after_epochs=1"])
    main([*args, f"out={tmp_path / 'b'}"])

    def rows(run):
        lines = (tmp_path / run / "metrics.jsonl").read_text().splitlines()
        return [json.loads(x) for x in lines if json.loads(x)["split"] == "train"]

    a, b = rows("a"), rows("b")
    assert len(a) == len(b) > 2
    assert [r["loss"] for r in a] == pytest.approx([r["loss"] for r in b], rel=1e-6)


def test_unknown_loader_is_refused_before_anything_is_written(smoke_corpus, tmp_path):
    from jepax.cli import main

    out = tmp_path / "x"
    with pytest.raises((SystemExit, ValueError), match="train.loader must be one of windows"):
        main(["train", f"data={smoke_corpus}", "preset=smoke", f"out={out}", "train.loader=fast"])
    assert not out.exists()


def test_segment_windows_cover_the_episode_runs(ds):
    plan = EpochPlan(ds, batch=8, group_batches=1, segment_windows=4, seed=0)
    sizes = np.array([len(s) for s in plan.segments])
    assert sizes.max() <= 4 and sizes.sum() == len(ds)
    for s in plan.segments:  # one episode, consecutive rows
        assert len(set(ds.index[s, 0])) == 1
        assert np.all(np.diff(ds.index[s, 1]) == 1)
