"""Synthetic latents for the probe tests: exactly known dynamics, seeded."""

from __future__ import annotations

import numpy as np
import pytest


def linear_latents(
    episodes: int = 40, length: int = 40, dim: int = 8, action_dim: int = 2, seed: int = 0
) -> dict:
    """Action-conditioned linear dynamics z_{t+1} = M z_t + B a_t (M a damped rotation).

    Returns the arrays of a latents file (z, action, episode) plus the true (M, B).
    """
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(dim, dim)))
    m = 0.9 * q
    b = rng.normal(size=(dim, action_dim))
    z = np.zeros((episodes, length, dim))
    a = rng.normal(size=(episodes, length, action_dim))
    z[:, 0] = rng.normal(size=(episodes, dim)) * 2
    for t in range(length - 1):
        z[:, t + 1] = z[:, t] @ m.T + a[:, t] @ b.T
    return {
        "z": z.reshape(-1, dim).astype(np.float32),
        "action": a.reshape(-1, action_dim).astype(np.float32),
        "episode": np.repeat(np.arange(episodes), length).astype(np.int64),
        "M": m,
        "B": b,
    }


def random_walk_latents(
    episodes: int = 40, length: int = 40, dim: int = 8, action_dim: int = 2, seed: int = 0
) -> dict:
    """z_{t+1} = z_t + noise, with actions drawn independently of the latents."""
    rng = np.random.default_rng(seed)
    z = np.cumsum(rng.normal(size=(episodes, length, dim)), axis=1)
    a = rng.normal(size=(episodes, length, action_dim))
    return {
        "z": z.reshape(-1, dim).astype(np.float32),
        "action": a.reshape(-1, action_dim).astype(np.float32),
        "episode": np.repeat(np.arange(episodes), length).astype(np.int64),
    }


@pytest.fixture
def linear():
    return linear_latents()


@pytest.fixture
def walk():
    return random_walk_latents()


@pytest.fixture(scope="session")
def make_linear():
    """The :func:`linear_latents` factory, for tests that need other sizes."""
    return linear_latents
