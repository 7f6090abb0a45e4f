"""`jepax collect suite=<env>`: smoke corpora of the four LeWM environments."""

import json

import h5py
import numpy as np
import pytest
from omegaconf import OmegaConf

from jepax.envs.lewm.swm import swm_available

ok, why = swm_available()
pytestmark = pytest.mark.skipif(not ok, reason=why)
ENVS = ("pusht", "tworoom", "cube", "reacher")
WIDTH = {"pusht": 10, "tworoom": 10, "cube": 25, "reacher": 10}


@pytest.fixture(scope="module")
def corpora(tmp_path_factory):
    from jepax.cli import main

    root = tmp_path_factory.mktemp("lewm-corpora")
    for env in ENVS:
        main(["collect", f"suite={env}", "preset=smoke", f"out={root / env}"])
    return root


def _episode(corpus, m, i):
    e = m["episodes"][i]
    with h5py.File(corpus / m["shards"][e["shard"]]["file"], "r") as h:
        r = slice(e["offset"], e["offset"] + e["length"])
        return {k: h[k][r] for k in ("pixels", "action", "sim_state", "ee_pos", "obj_pos")}, e


@pytest.mark.parametrize("env", ENVS)
def test_corpus_round_trips(corpora, env):
    from jepax.data.corpus import read_manifest, validate_shard
    from jepax.data.windows import WindowDataset

    m = read_manifest(corpora / env)
    assert m["suite"] == env and m["configs"] == [f"lewm-{env}"]
    assert m["action"] == {
        "dim": WIDTH[env] // 5,
        "frameskip": 5,
        "chunk_dim": WIDTH[env],
    }
    assert m["counts"]["episodes"] == 6 and m["image_size"] == 32
    for s in m["shards"]:
        info = validate_shard(corpora / env / s["file"])
        assert info["env"] == env and info["chunk_action_dim"] == WIDTH[env]
    ep, e = _episode(corpora / env, m, 0)
    assert ep["pixels"].shape == (e["length"], 32, 32, 3) and ep["pixels"].dtype == np.uint8
    assert ep["action"].shape == (e["length"], WIDTH[env])
    assert not ep["action"][-1].any()  # the last row has no successor
    assert np.abs(ep["action"][:-1]).max() <= 1.0
    w = WindowDataset(corpora / env, "train", history=3)[0]
    assert w["action"].shape[-1] == WIDTH[env]


@pytest.mark.parametrize("env", ENVS)
def test_actions_lead_from_each_row_to_the_next(corpora, env):
    """Replaying row r's chunk from the episode's seed reproduces row r + 1's state; the chunk
    of the wrong row does not (so the test can fail)."""
    from jepax.data.corpus import read_manifest
    from jepax.envs.lewm import make_env

    m = read_manifest(corpora / env)
    ep, e = _episode(corpora / env, m, 1)
    sim = make_env(env, image_size=32, seed=0)
    try:

        def replay(chunks):
            sim.reset(e["seed"])
            states = [sim.sim_state()]
            for chunk in chunks:
                for a in chunk.reshape(5, -1):
                    sim.step(a)
                states.append(sim.sim_state())
            return np.stack(states)

        n = min(4, e["length"] - 1)
        got = replay(ep["action"][:n])
        np.testing.assert_allclose(got, ep["sim_state"][: n + 1], rtol=1e-5, atol=1e-5)
        shifted = replay(ep["action"][1 : n + 1])
        assert np.abs(shifted[1:] - ep["sim_state"][1 : n + 1]).max() > 1e-3
    finally:
        sim.close()


def test_resume_keeps_whole_shards_and_redoes_a_corrupt_one(tmp_path):
    from jepax.cli import main

    out = tmp_path / "tw"
    main(["collect", "suite=tworoom", "preset=smoke", f"out={out}"])
    shards = sorted((out / "shards").glob("*.h5"))
    first = shards[0].read_bytes()
    shards[1].write_bytes(shards[1].read_bytes()[:1000])  # a half-written file
    main(["collect", "suite=tworoom", "preset=smoke", f"out={out}"])
    assert shards[0].read_bytes() == first  # untouched
    m = json.loads((out / "manifest.json").read_text())
    assert m["counts"]["episodes"] == 6


def test_bad_suite_and_policy(tmp_path):
    from jepax.cli import main

    with pytest.raises(SystemExit, match="unknown suite 'atari'"):
        main(["collect", "suite=atari", f"out={tmp_path}"])
    with pytest.raises(SystemExit, match="policies"):
        main(["collect", "suite=pusht", "preset=smoke", "policy=expert", f"out={tmp_path}"])


def test_tworoom_decoding_target_is_the_agent(corpora, tmp_path):
    """Scenes without objects decode the effector (agent) position only."""
    from jepax.cli import main
    from jepax.eval.probes.latents import load_latents

    run = tmp_path / "run"
    main(
        [
            "train",
            "arm=visual",
            f"data={corpora / 'tworoom'}",
            "preset=smoke",
            f"out={run}",
            "train.progress=false",
        ]
    )
    main(
        [
            "probe",
            "latents",
            f"run={run}",
            f"data={corpora / 'tworoom'}",
            f"out={tmp_path / 'z.npz'}",
        ]
    )
    lat = load_latents(tmp_path / "z.npz")
    assert lat.target_groups == {"effector_pos": [0, 1, 2]}
    assert lat.action.shape[1] == 10


def test_forecast_protocol_is_singletask_on_lewm_latents(corpora, tmp_path):
    from jepax.cli import main
    from jepax.eval.probes.dispatch import auto_protocol
    from jepax.pipelines import probe_protocol_of

    run = tmp_path / "run"
    data = corpora / "reacher"
    main(
        [
            "train",
            "arm=visual",
            f"data={data}",
            "preset=smoke",
            f"out={run}",
            "train.progress=false",
        ]
    )
    # The corpus's action width is a derived value: in the resolved record, not in config.yaml.
    composed, resolved = (OmegaConf.load(run / f) for f in ("config.yaml", "resolved.yaml"))
    assert resolved.model.action_dim == 10 != composed.model.action_dim
    derived = json.loads((run / "meta.json").read_text())["derived"]
    assert derived["model.action_dim"]["value"] == 10
    assert derived["model.action_dim"]["composed"] == composed.model.action_dim
    # ... and a second call resumes that run (compared as built, not as composed).
    main(["train", "arm=visual", f"data={data}", "preset=smoke", f"out={run}"])
    z = tmp_path / "z.npz"
    main(["probe", "latents", f"run={run}", f"data={data}", f"out={z}"])
    assert auto_protocol(z, probe_protocol_of) == "singletask"
    assert auto_protocol(tmp_path / "missing.npz", probe_protocol_of) == "multitask"
    main(["probe", "forecast", f"latents={z}", "preset=smoke", f"out={tmp_path / 'f'}"])
    f = json.loads((tmp_path / "f" / "forecast.json").read_text())
    assert f["protocol"]["protocol"] == "singletask" and f["protocol"]["head"] == "residual"
    # `probe.protocol=auto` resolves into the result's record; the config stays as given.
    from jepax.eval.probes.config import ProbeConfig
    from jepax.eval.probes.dispatch import probe_forecast

    c = ProbeConfig(kind="forecast", latents=str(z), preset="smoke")
    c.probe.steps, c.probe.horizon, c.progress = 5, 5, False
    assert probe_forecast(c, probe_protocol_of)["protocol"]["protocol"] == "singletask"
    assert c.probe.protocol == "auto"


def test_merge_refuses_shards_of_two_environments(corpora, tmp_path):
    import shutil

    from jepax.collect.merge import merge
    from jepax.data.corpus import CorpusError

    (tmp_path / "shards").mkdir()
    for env in ("pusht", "cube"):
        src = sorted((corpora / env / "shards").glob("*.h5"))[0]
        shutil.copy(src, tmp_path / "shards" / src.name)
    with pytest.raises(CorpusError, match="different environments"):
        merge(tmp_path)
    assert not (tmp_path / "manifest.json").exists()


def test_collection_console_has_no_library_warnings(tmp_path):
    """gymnasium warnings raised inside swm's env code are silenced at their source (by
    message); JEPAX_DEBUG=1 shows them again."""
    import os
    import subprocess
    import sys

    argv = [sys.executable, "-m", "jepax.cli", "collect", "suite=pusht", "preset=smoke"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("JEPAX_DEBUG", None)
    quiet = subprocess.run(
        [*argv, f"out={tmp_path / 'a'}", "workers=1"], capture_output=True, text=True, env=env
    )
    assert quiet.returncode == 0, quiet.stderr
    assert "WARN" not in quiet.stderr + quiet.stdout, quiet.stderr
    loud = subprocess.run(
        [*argv, f"out={tmp_path / 'b'}", "workers=1"],
        capture_output=True,
        text=True,
        env={**env, "JEPAX_DEBUG": "1"},
    )
    assert loud.returncode == 0 and "Casting input x to numpy array" in loud.stderr
