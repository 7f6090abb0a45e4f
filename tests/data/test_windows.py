"""WindowDataset's in-memory frame cache: same windows, one read per frame, refused sizes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from jepax.data.windows import WindowDataset


def test_cached_frames_give_the_same_windows_and_are_read_once(smoke_corpus, monkeypatch):
    plain = WindowDataset(smoke_corpus, "train", history=3)
    cached = WindowDataset(smoke_corpus, "train", history=3, frame_cache_mb=1024)
    assert not plain.cache_frames and cached.cache_frames
    rows = []
    read = cached._frames
    monkeypatch.setattr(
        cached, "_frames", lambda shard, a, b: rows.append(b - a) or read(shard, a, b)
    )
    order = np.random.default_rng(0).permutation(len(plain))
    for _ in range(2):  # two epochs
        for i in order:
            a, b = plain[int(i)], cached[int(i)]
            assert a.keys() == b.keys()
            for k in a:
                assert torch.equal(a[k], b[k]), k
    # Every episode inflated once, whole: as many rows as the split holds, not T per window.
    assert sum(rows) == sum(e["length"] for e in cached.ep)
    assert len(rows) == len({int(j) for j in cached.index[:, 0]})
    # The cache hands out copies: a consumer writing into a window leaves the cache intact.
    w = cached[0]["pixels"]
    w.fill_(7)
    assert torch.equal(cached[0]["pixels"], plain[0]["pixels"])


def test_frame_cache_is_skipped_above_its_size_and_negative_sizes_are_refused(smoke_corpus):
    ds = WindowDataset(smoke_corpus, "train", history=3)
    mib = ds.frame_cache_bytes() / 2**20
    assert mib > 0
    assert not WindowDataset(smoke_corpus, "train", history=3, frame_cache_mb=mib / 2).cache_frames
    assert WindowDataset(smoke_corpus, "train", history=3, frame_cache_mb=mib).cache_frames
    blind = WindowDataset(smoke_corpus, "train", history=3, with_pixels=False, frame_cache_mb=1e3)
    assert not blind.cache_frames
    with pytest.raises(ValueError, match="frame_cache_mb must be >= 0"):
        WindowDataset(smoke_corpus, "train", history=3, frame_cache_mb=-1)
