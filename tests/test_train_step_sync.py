"""The training step reads nothing back to the host (no GPU sync per step), checked on a CPU.

On a GPU every ``.item()``, ``bool(t)``, ``float(t)``, ``.tolist()`` or ``.cpu()`` of a device
tensor waits for all queued kernels. The test records every such call made while steps 2-3 run
through ``jepax.train.train`` (training step, backward, optimizer, every callback) and allows
only two sources: AdamW's step counters (host tensors unless ``capturable``; the fused kernel
has none) and MetricsLog reading the *previous* step's values, which were copied to pinned host
memory without blocking (its NaN check happens there, one step late, before any checkpoint).
"""

from __future__ import annotations

import collections
import traceback

import lightning as L
import pytest
import torch

from jepax.testing import SyntheticWindows
from jepax.train import compose_config, train

READS = ("item", "__bool__", "__float__", "__int__", "tolist", "cpu")


@pytest.fixture
def host_reads(monkeypatch):
    """Counter of (method, first frame outside torch internals) while ``active[0]`` is True."""
    active = [False]
    calls: collections.Counter = collections.Counter()

    def wrap(name):
        original = getattr(torch.Tensor, name)

        def recorded(self, *args, **kwargs):
            if active[0]:
                frames = traceback.extract_stack()[:-1]
                caller = next(
                    (f for f in reversed(frames) if "/torch/_" not in f.filename), frames[-1]
                )
                calls[(name, f"{caller.filename.split('site-packages/')[-1]}:{caller.name}")] += 1
            return original(self, *args, **kwargs)

        monkeypatch.setattr(torch.Tensor, name, recorded)

    for name in READS:
        wrap(name)
    return active, calls


class _Window(L.Callback):
    """Recording on from the start of the batch of step 2 to the start of step 4's: steps 2
    and 3 whole, Lightning's own per-step bookkeeping after the callbacks included."""

    def __init__(self, active):
        self.active = active

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.active[0] = trainer.global_step in (2, 3)


@pytest.mark.parametrize("arm", ["visual", "jepax"])
def test_training_step_has_no_host_reads(arm, host_reads, tmp_path, monkeypatch):
    active, calls = host_reads
    init = L.Trainer.__init__

    def with_window(self, *args, **kwargs):
        kwargs["callbacks"] = [_Window(active), *kwargs["callbacks"]]
        init(self, *args, **kwargs)

    monkeypatch.setattr(L.Trainer, "__init__", with_window)
    cfg = compose_config(
        "smoke",
        [f"arm={arm}", f"out={tmp_path / 'run'}", "train.steps=6", "train.val_points=1"],
    )
    train(
        cfg,
        SyntheticWindows(64, 32, 3, seed=0),  # 8 steps an epoch: none ends in the window
        SyntheticWindows(8, 32, 3, seed=1),
    )
    assert calls, "the recorder saw nothing: the test would pass whatever the step does"
    unexpected = {
        k: n
        for k, n in calls.items()
        if not k[1].startswith("torch/optim/")
        and not k[1].endswith("jepax/train/callbacks.py:_emit")
    }
    assert not unexpected, f"host reads in the training step: {unexpected}"
    emits = sum(n for k, n in calls.items() if k[1].endswith("jepax/train/callbacks.py:_emit"))
    assert emits == 2  # one deferred read per step: steps 1 and 2 read during steps 2 and 3
