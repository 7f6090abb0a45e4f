"""Fixtures of the model tests: smoke-sized configs and a synthetic window batch."""

from __future__ import annotations

import pytest
from torch.utils.data import default_collate

from jepax.testing import SyntheticWindows
from jepax.train import compose_config


@pytest.fixture(scope="session")
def smoke_cfg():
    """The composed smoke RunConfig."""
    return compose_config("smoke")


@pytest.fixture
def batch():
    """A window batch of 6 windows, 32 px, H = 3."""
    ds = SyntheticWindows(num_windows=6, image_size=32, history=3, seed=0)
    return default_collate([ds[i] for i in range(len(ds))])
