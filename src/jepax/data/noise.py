"""Collection noise (paper Appendix G, "Data").

Noise is injected into the expert while it acts, so every noisy episode is a physically
consistent rollout of a perturbed policy. Two levels:

* waypoint displacement ~ N(0, sigma_p^2 I_3), drawn at each replanning tick and held for the
  whole replan segment (so replanning cannot average it away), then clipped into the workspace;
* Ornstein-Uhlenbeck action noise  x <- (1 - theta) x + eps,  eps ~ N(0, sigma_step^2 s^2),
  sigma_step = sigma_a * sqrt(2 theta - theta^2), so the stationary std per dimension is
  sigma_a * s; the sample is added to the expert's action and the sum clipped to [-1, 1].

Both sigmas are `k * BASE_SIGMA_*`, with k the per-family calibration factor (`calibrate.py`).
The base values are the paper's sigmas divided by its k (they agree across the four tiers):
sigma_p = 3.84e-3 m and sigma_a = 0.1 at k = 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jepax.data.batch import ACTION_DIM

THETA = 0.15
ACTION_SCALE = np.array([1.0, 1.0, 1.0, 1.0, 0.25])
"""Per-dimension OU scale s: the gripper channel gets a quarter of the amplitude."""
BASE_SIGMA_P = 3.84e-3
BASE_SIGMA_A = 0.1


@dataclass(frozen=True)
class NoiseLevel:
    """Noise magnitudes of one tier for one family."""

    sigma_p: float = 0.0
    sigma_a: float = 0.0

    @classmethod
    def from_k(cls, k: float) -> NoiseLevel:
        if not np.isfinite(k) or k < 0:
            raise ValueError(f"calibration factor k must be a finite non-negative number, got {k}")
        return cls(sigma_p=k * BASE_SIGMA_P, sigma_a=k * BASE_SIGMA_A)

    @property
    def clean(self) -> bool:
        return self.sigma_p == 0.0 and self.sigma_a == 0.0


class ExpertNoise:
    """Stateful noise process for one episode, driven by its own generator."""

    def __init__(self, level: NoiseLevel, rng: np.random.Generator, theta: float = THETA):
        self.level = level
        self.rng = rng
        self.theta = theta
        self.sigma_step = level.sigma_a * np.sqrt(2 * theta - theta**2)
        self.x = np.zeros(ACTION_DIM)
        self.offset = np.zeros(3)

    def new_segment(self) -> np.ndarray:
        """Draw the waypoint displacement held for the next replan segment (3,)."""
        self.offset = (
            self.rng.normal(0.0, self.level.sigma_p, 3) if self.level.sigma_p else np.zeros(3)
        )
        return self.offset

    def perturb(self, action: np.ndarray) -> np.ndarray:
        """Advance the OU process one step and return clip(action + x, -1, 1)."""
        if self.level.sigma_a:
            eps = self.rng.normal(0.0, 1.0, ACTION_DIM) * self.sigma_step * ACTION_SCALE
            self.x = (1 - self.theta) * self.x + eps
        return np.clip(np.asarray(action) + self.x, -1.0, 1.0)
