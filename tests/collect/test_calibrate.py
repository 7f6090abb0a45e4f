"""Bisection calibration of the noise factor k."""

import json

import numpy as np
import pytest

from jepax.collect import calibrate


@pytest.fixture
def logistic_failure(monkeypatch):
    """A failure rate that rises smoothly with log k (k = 2 gives 50%)."""
    calls = []

    def fake(configs, k, episodes, seed):
        calls.append(k)
        return float(1 / (1 + np.exp(-3 * np.log(k / 2))))

    monkeypatch.setattr(calibrate, "failure_rate", fake)
    return calls


@pytest.mark.parametrize("tier", ["band", "s50", "s20", "s0"])
def test_bisection_lands_in_band(logistic_failure, tier):
    cal = calibrate.calibrate_group("g", ["c"], tier, 10, 20, 0, (0.1, 100.0))
    lo, hi = calibrate.TIERS[tier]
    assert cal.in_band and lo <= cal.failure_rate <= hi
    assert cal.trace[-1] == (cal.k, cal.failure_rate)


def test_clean_tier_needs_no_calibration(logistic_failure):
    cal = calibrate.calibrate_group("g", ["c"], "clean", 10, 20, 0, (0.1, 100.0))
    assert cal.k == 0.0 and not logistic_failure


def test_results_are_saved_and_reused(logistic_failure, tmp_path):
    path = tmp_path / "cal.json"
    groups = {"g": ["c"]}
    first = calibrate.load_or_calibrate(
        path, groups, ["band"], 10, 20, 0, (0.1, 100.0), log=lambda s: None
    )
    n = len(logistic_failure)
    again = calibrate.load_or_calibrate(
        path, groups, ["band"], 10, 20, 0, (0.1, 100.0), log=lambda s: None
    )
    assert len(logistic_failure) == n, "reused, not recomputed"
    assert again[("g", "band")].k == first[("g", "band")].k
    assert "g/band" in json.loads(path.read_text())


def test_parallel_calibration_equals_serial(tmp_path):
    """Real bisections on 2 processes give exactly the serial results (same episode seeds)."""
    args = ({"pushing": ["push-block"]}, ["band", "s0"], 2, 1, 0, (0.1, 100.0))
    serial = calibrate.load_or_calibrate(tmp_path / "a.json", *args, log=lambda s: None)
    parallel = calibrate.load_or_calibrate(
        tmp_path / "b.json", *args, log=lambda s: None, workers=2
    )
    assert serial == parallel
    assert json.loads((tmp_path / "a.json").read_text()) == json.loads(
        (tmp_path / "b.json").read_text()
    )
