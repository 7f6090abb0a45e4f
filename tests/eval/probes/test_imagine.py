"""`jepax probe imagine`: rollout comparison with an oracle predictor; the CLI end to end."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from jepax.eval.probes.config import ProbeFitConfig, resolve_fit
from jepax.eval.probes.imagine import Episode, cycle_starts, fit_state_decoder, imagine_cycle

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class OraclePredictor:
    """A "predictor" that returns the episode's true future latents.

    It finds the start row from the last observed latent and checks that it was handed the
    recorded chunks of the observed history and of the cycle, in order.
    """

    history = 3

    def __init__(self, ep: Episode) -> None:
        self.ep = ep
        self.calls: list[tuple[int, int]] = []

    def rollout(self, z0_hist: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        z = torch.from_numpy(self.ep.z)
        h0, n = z0_hist.shape[-2], actions.shape[-2] - (z0_hist.shape[-2] - 1)
        start = int(torch.nonzero((z == z0_hist[0, -1]).all(1))[0, 0])
        assert torch.equal(z0_hist[0], z[start - h0 + 1 : start + 1])
        assert torch.equal(actions[0], torch.from_numpy(self.ep.action[start - h0 + 1 : start + n]))
        self.calls.append((start, h0))
        return z[start + 1 : start + 1 + n][None]


@pytest.fixture
def episode():
    rng = np.random.default_rng(0)
    T, D = 18, 8
    z = rng.normal(size=(T, D)).astype(np.float32)
    w = rng.normal(size=(D, 6)) * 0.05
    return Episode(
        id=0,
        config="toy",
        z=z,
        action=rng.normal(size=(T, 25)).astype(np.float32),
        state=z @ w + np.r_[0.0, 0.6, 0.05, 0.0, 0.6, 0.15],
    )


def test_cycle_starts_drop_cycles_past_the_end():
    assert cycle_starts(16, 5, 3) == [0, 5, 10]  # the last terminal row is 15
    assert cycle_starts(15, 5, 3) == [0, 5]
    assert cycle_starts(5, 5, 3) == []


def test_perfect_predictor_terminal_error_is_the_decoders_own(episode):
    """Fed the true future latents, the imagined states are the decoder's reading of the true
    frames, so the terminal error is exactly the decoder's error on the terminal rows."""
    fit = resolve_fit(ProbeFitConfig(steps=20, batch=16, width=32), "decode")
    decoder, _ = fit_state_decoder(episode.z, episode.state, fit, seed=0)
    oracle = OraclePredictor(episode)
    starts = cycle_starts(len(episode.z), 5, 3)
    for s in starts:
        r = imagine_cycle(oracle, decoder, episode, s, cycle=5, history=3)
        assert r["rows"] == list(range(s, s + 6)) and r["history"] == min(3, s + 1)
        np.testing.assert_allclose(r["imagined"], r["decoded_observed"], atol=1e-9)
        np.testing.assert_allclose(r["true"], episode.state[s : s + 6])
        assert r["terminal_error_cm"] == pytest.approx(r["decoder_terminal_error_cm"], abs=1e-6)
        floor = 100 * np.linalg.norm(decoder(episode.z[s + 5 : s + 6])[0, :3] - r["true"][-1][:3])
        assert r["terminal_error_cm"] == pytest.approx(floor, abs=1e-6)
    assert oracle.calls == [(0, 1), (5, 3), (10, 3)]


def test_probe_imagine_cli(smoke_run, smoke_corpus, tmp_path):
    from jepax.cli import main

    out = tmp_path / "imagine"
    main(
        [
            "probe",
            "imagine",
            f"run={smoke_run}",
            f"data={smoke_corpus}",
            f"out={out}",
            "preset=smoke",
            "probe.steps=30",
            "imagine.episodes=2",
            "imagine.render_size=48",
        ]
    )
    r = json.loads((out / "imagine.json").read_text())
    assert {"mean_terminal_error_cm", "decoder", "episodes", "figures", "protocol"} <= set(r)
    p = r["protocol"]
    assert (p["cycle_rows"], p["cycle_env_actions"], p["cycles"]) == (5, 25, 3)
    assert p["decoder_fit"]["steps"] == 30 and p["split"] == "test"
    assert len(r["episodes"]) == len(p["episodes"]) == 2
    assert set(r["decoder"]["r2"]) == {"object_pos", "effector_pos"}
    terminal = []
    for e in r["episodes"]:
        assert 1 <= len(e["cycles"]) <= 3
        for k, c in enumerate(e["cycles"]):
            assert c["cycle"] == k and c["start_row"] == 5 * k
            for key in ("true", "imagined", "decoded_observed"):
                assert np.asarray(c[key]).shape == (6, 6)
            assert len(c["error_cm"]) == 6
            assert math.isfinite(c["terminal_error_cm"]) and c["terminal_error_cm"] >= 0
            terminal.append(c["terminal_error_cm"])
    assert p["cycles_evaluated"] == len(terminal)
    assert r["mean_terminal_error_cm"] == pytest.approx(np.mean(terminal))
    for name in ("imagine.png", "imagine_render.png"):
        assert (out / name).read_bytes()[:8] == PNG_MAGIC
