"""Shared fixtures: a real smoke corpus, collected once per pytest run."""

from __future__ import annotations

import os

# Headless MuJoCo rendering, chosen before any test module imports mujoco itself (as
# `jepax.envs` does on import): mujoco fixes its GL backend when first imported, and a test
# module that imports mujoco before anything imported jepax.envs (tests/collect/
# test_lewm_import.py, when it is collected first) would leave every later renderer without a
# context. An explicit MUJOCO_GL in the environment wins.
os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402
import torch  # noqa: E402

# The test machine has 2 cores shared with other jobs; one intra-op thread avoids OpenMP
# spin-wait contention that otherwise slows small ops down by 10-100x. Set once for the whole
# test run (spawned worker processes set it themselves).
torch.set_num_threads(1)


def pytest_configure(config):
    """The test output shows what a user's console shows. pytest resets the warning filters the
    commands set, so the gymnasium warnings raised inside stable-worldmodel's env code, which
    jepax silences at the source, are silenced here as well (same messages)."""
    from jepax.envs.lewm.swm import SWM_ENV_NOISE

    for message in SWM_ENV_NOISE:
        config.addinivalue_line("filterwarnings", f"ignore:{message}:UserWarning")
    # torch's inductor imports torch.utils.mkldnn on the first torch.compile; Python hides a
    # DeprecationWarning raised inside a library from users, pytest shows it.
    config.addinivalue_line(
        "filterwarnings", "ignore:`torch.jit.script_method` is deprecated:DeprecationWarning"
    )


@pytest.fixture(scope="session")
def smoke_corpus(tmp_path_factory):
    """A corpus made by `jepax collect preset=smoke` (4 configurations, 32 px, ~20 s)."""
    from jepax.cli import main

    out = tmp_path_factory.mktemp("smoke_corpus")
    main(["collect", "preset=smoke", f"out={out}"])
    return out


@pytest.fixture(scope="session")
def smoke_run(smoke_corpus, tmp_path_factory):
    """A `visual` arm trained for 1 epoch at the smoke preset on the smoke corpus."""
    from jepax.cli import main

    out = tmp_path_factory.mktemp("smoke_run") / "visual"
    main(
        [
            "train",
            "arm=visual",
            f"data={smoke_corpus}",
            "preset=smoke",
            f"out={out}",
            "train.epochs=1",
        ]
    )
    return out


@pytest.fixture(scope="session")
def smoke_prior(smoke_corpus, tmp_path_factory):
    """An action VAE trained for a few steps on the smoke corpus."""
    from jepax.cli import main

    out = tmp_path_factory.mktemp("smoke_prior")
    main(["train-action-prior", f"data={smoke_corpus}", "preset=smoke", f"out={out}"])
    return out / "action_prior"
