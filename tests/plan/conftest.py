"""Fixtures of the planner tests (the toys themselves live in plan_toys.py)."""

from __future__ import annotations

import pytest

from jepax.plan.action_vae import fit_action_vae, load_action_chunks
from jepax.plan.config import ActionPriorConfig


@pytest.fixture(scope="session")
def smoke_prior(smoke_corpus):
    """An action VAE trained for 300 steps on the smoke corpus's training chunks (seconds)."""
    chunks = load_action_chunks(smoke_corpus, "train")
    cfg = ActionPriorConfig(steps=300, batch_size=64, log_every=1000)
    return fit_action_vae(chunks, cfg, seed=0), chunks
