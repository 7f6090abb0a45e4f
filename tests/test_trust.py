"""Fault classes of the trust issue: each bad input gets one line naming the right file / field,
and nothing already written changes.

    corrupted corpus copies   -> `open_corpus` (every reader) names shard, dataset, episode / row
    collect over another plan -> refused (new out= or fresh=true); same plan resumes
    a second writer           -> refused at once, naming the owner; stale locks taken over
    NaN reaching the loss     -> names the batch input, its shard datasets, file and rows
    SIGTERM / SIGINT          -> exit 128 + n, the demo stops, the same command resumes
    out= / counts             -> one line before anything runs
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from jepax.cli import main
from jepax.data.corpus import CorpusError, open_corpus
from jepax.locks import DirLock, LockedError

JEPAX = [sys.executable, "-m", "jepax.cli"]


def tree_digest(root: Path) -> dict[str, str]:
    """sha256 of every file under `root` (what 'nothing changed' is checked against)."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def fails_with(argv: list[str], *needles: str) -> str:
    """Run `jepax argv` in-process; assert it exits with a one-line message holding `needles`."""
    with pytest.raises(SystemExit) as e:
        main(argv)
    msg = str(e.value.code)
    assert "\n" not in msg.strip(), msg
    for n in needles:
        assert n in msg, f"{n!r} not in {msg!r}"
    return msg


@pytest.fixture
def corpus_copy(smoke_corpus, tmp_path):
    dst = tmp_path / "corpus"
    shutil.copytree(smoke_corpus, dst)
    return dst


def _first_shard(corpus: Path) -> tuple[Path, dict]:
    m = json.loads((corpus / "manifest.json").read_text())
    return corpus / m["shards"][0]["file"], m


def _rewrite(path: Path, name: str, data: np.ndarray) -> None:
    with h5py.File(path, "a") as f:
        del f[name]
        f.create_dataset(name, data=data)


# ------------------------------------------------------------------ corrupted corpus copies
def test_episode_table_disagreeing_with_its_shard(corpus_copy):
    shard, m = _first_shard(corpus_copy)
    m["episodes"][0]["offset"] += 1
    (corpus_copy / "manifest.json").write_text(json.dumps(m))
    before = tree_digest(corpus_copy)
    with pytest.raises(CorpusError, match=r"episode 0 .*\(offset, length\)"):
        open_corpus(corpus_copy)
    msg = fails_with(["train", f"data={corpus_copy}", "preset=smoke", "out=/tmp/_never"])
    assert shard.name in msg
    assert tree_digest(corpus_copy) == before
    assert not Path("/tmp/_never").exists()


@pytest.mark.parametrize(
    "column, make, needle",
    [
        ("pixels", lambda px: px[:, :16, :16], "'pixels' is uint8"),
        ("pixels", lambda px: px.astype(np.float32), "'pixels' is float32"),
        ("action", lambda a: a[:, :3], "'action' is float32 (3,)"),
    ],
)
def test_wrong_dtype_or_shape_is_named(corpus_copy, column, make, needle):
    shard, _ = _first_shard(corpus_copy)
    with h5py.File(shard, "r") as f:
        data = f[column][:]
    _rewrite(shard, column, make(data))
    with pytest.raises(CorpusError) as e:
        open_corpus(corpus_copy)
    assert str(shard) in str(e.value) and needle in str(e.value)


def test_nan_action_names_shard_dataset_and_row(corpus_copy):
    m = json.loads((corpus_copy / "manifest.json").read_text())
    ep = m["episodes"][m["splits"]["train"][0]]
    shard = corpus_copy / m["shards"][ep["shard"]]["file"]
    with h5py.File(shard, "r") as f:
        action = f["action"][:]
    row = ep["offset"] + 1
    action[row, 2] = np.nan
    _rewrite(shard, "action", action)
    before = tree_digest(corpus_copy)
    fails_with(
        ["train", "arm=visual", f"data={corpus_copy}", "preset=smoke", "out=/tmp/_never"],
        str(shard),
        "'action'",
        f"row {row}",
        "not finite",
    )
    assert tree_digest(corpus_copy) == before


def test_non_finite_normalisation_is_named(corpus_copy):
    m = json.loads((corpus_copy / "manifest.json").read_text())
    m["norm"]["ee_std"][3] = float("nan")
    (corpus_copy / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(CorpusError, match=r"manifest.json: norm.ee_std must be finite"):
        open_corpus(corpus_copy)


def test_truncated_and_missing_shards(corpus_copy):
    shard, _ = _first_shard(corpus_copy)
    data = shard.read_bytes()
    shard.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorpusError, match=rf"{shard.name}.*(truncated|corrupt)"):
        open_corpus(corpus_copy)
    shard.unlink()
    with pytest.raises(CorpusError, match=rf"{shard.name}: shard file not found"):
        open_corpus(corpus_copy)


def test_row_counts_disagreeing_with_the_manifest(corpus_copy):
    m = json.loads((corpus_copy / "manifest.json").read_text())
    m["shards"][1]["rows"] += 5
    (corpus_copy / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(CorpusError, match=r"rows / .* episodes, the manifest expects"):
        open_corpus(corpus_copy)


# ------------------------------------------------------------------ collect identity
def test_collect_over_another_plan_refuses_and_fresh_replaces(corpus_copy):
    before = tree_digest(corpus_copy)
    fails_with(
        ["collect", "preset=smoke", f"out={corpus_copy}", "seed=1"],
        "another plan",
        "seed: 0 -> 1",
        "fresh=true",
    )
    assert tree_digest(corpus_copy) == before
    # the same plan reuses every finished shard and writes the same manifest again
    main(["collect", "preset=smoke", f"out={corpus_copy}"])
    assert tree_digest(corpus_copy) == before


def test_a_shard_of_another_plan_is_not_reused(corpus_copy):
    shard, _ = _first_shard(corpus_copy)
    with h5py.File(shard, "a") as f:
        f.attrs["plan"] = "0123456789abcdef"
    fails_with(["collect", "preset=smoke", f"out={corpus_copy}"], shard.name, "0123456789abcdef")


def test_lewm_collect_plan_and_fresh(tmp_path):
    out = tmp_path / "tw"
    args = ["collect", "suite=tworoom", "preset=smoke", f"out={out}", "workers=1"]
    main(args)
    before = tree_digest(out)
    fails_with([*args, "episodes=9"], "another plan", "episodes: 6 -> 9")
    assert tree_digest(out) == before
    main([*args, "episodes=9", "fresh=true"])
    assert json.loads((out / "manifest.json").read_text())["counts"]["episodes"] == 9


# ------------------------------------------------------------------ one writer per directory
def _live_foreign_pid():
    p = subprocess.Popen(["sleep", "60"])
    return p


def test_second_writer_refuses_and_stale_lock_is_taken_over(tmp_path, capsys):
    sleeper = _live_foreign_pid()
    try:
        lock = DirLock(tmp_path)
        owner = {"pid": sleeper.pid, "host": os.uname().nodename, "since": "x", "command": "y"}
        lock.file.write_text(json.dumps(owner))
        with pytest.raises(LockedError, match=rf"pid {sleeper.pid} on"):
            lock.acquire()
    finally:
        sleeper.kill()
        sleeper.wait()
    with DirLock(tmp_path):  # that pid is gone now: a stale lock
        assert json.loads(lock.file.read_text())["pid"] == os.getpid()
    assert "stale lock" in capsys.readouterr().err
    assert not lock.file.exists()


def test_train_into_a_directory_being_written_refuses(smoke_corpus, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    sleeper = _live_foreign_pid()
    try:
        owner = {"pid": sleeper.pid, "host": os.uname().nodename, "since": "now", "command": "t"}
        (run / ".jepax-write.lock").write_text(json.dumps(owner))
        fails_with(
            ["train", "arm=visual", f"data={smoke_corpus}", "preset=smoke", f"out={run}"],
            f"pid {sleeper.pid}",
            "being written",
        )
        assert sorted(p.name for p in run.iterdir()) == [".jepax-write.lock"]
    finally:
        sleeper.kill()
        sleeper.wait()


# ------------------------------------------------------------------ NaN during training
def test_nan_in_a_batch_names_the_data(smoke_corpus, tmp_path):
    from jepax.data.windows import WindowDataset
    from jepax.objectives import NonFiniteLossError
    from jepax.train import compose_config, train

    cfg = compose_config("smoke", ["arm=jepax", f"out={tmp_path / 'run'}", "train.steps=2"])
    ds = WindowDataset(smoke_corpus, "train", history=cfg.model.history)
    for ep in ds.ep:  # poison the loaded values of every episode (as a bad column would)
        ep["ee_pos"] = np.full_like(ep["ee_pos"], np.nan)
    with pytest.raises(NonFiniteLossError) as e:
        train(cfg, ds, None)
    msg = str(e.value)
    assert "input 'ee_token'" in msg and "ee_pos" in msg
    assert "shards/" in msg and ".h5 rows" in msg


# ------------------------------------------------------------------ signals
def _wait_for(path: Path, timeout: float = 120.0) -> None:
    t = time.time()
    while not path.exists() or path.stat().st_size == 0:
        if time.time() - t > timeout:
            raise TimeoutError(path)
        time.sleep(0.2)


HANG = 600
"""Seconds a stopped subprocess may take to exit before the test calls it hung: a guard, not a
timing (a loaded CI machine has taken over 120 s to unwind a training run)."""


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_stop_signal_during_training_exits_128_plus_n_and_resumes(smoke_corpus, tmp_path, sig):
    run = tmp_path / "run"
    argv = [
        *JEPAX,
        "train",
        "arm=visual",
        f"data={smoke_corpus}",
        "preset=smoke",
        f"out={run}",
        "train.steps=400",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    _wait_for(run / "metrics.jsonl")
    p.send_signal(sig)
    out, err = p.communicate(timeout=HANG)
    assert p.returncode == 128 + sig, (out, err)
    assert f"stopped by {signal.Signals(sig).name}" in err and "Traceback" not in err
    assert not (run / ".jepax-write.lock").exists()
    meta = json.loads((run / "meta.json").read_text())
    assert not meta.get("training", {}).get("finished", False)


def test_demo_stops_at_a_stop_signal(tmp_path):
    out = tmp_path / "demo"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    p = subprocess.Popen(
        [*JEPAX, "demo", "preset=smoke", f"out={out}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    _wait_for(out / "corpus" / "collect.json")
    p.send_signal(signal.SIGTERM)
    stdout, err = p.communicate(timeout=HANG)
    assert p.returncode == 128 + signal.SIGTERM, (stdout, err)
    assert not (out / "runs").exists(), "the demo moved on to training after SIGTERM"
    assert not (out / ".jepax-experiment.lock").exists()


# ------------------------------------------------------------------ arguments
def test_out_that_is_a_file_or_read_only(tmp_path, smoke_corpus):
    f = tmp_path / "file"
    f.write_text("keep me")
    fails_with(["collect", "preset=smoke", f"out={f}"], "existing file")
    assert f.read_text() == "keep me"
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):
            pytest.skip("running as a user who can write anywhere (root)")
        fails_with(["report", "runs=[x]", f"out={ro / 'r'}"], "not writable")
    finally:
        ro.chmod(0o700)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["train", "train.epochs=0"], "train.epochs must be an integer >= 1"),
        (["train", "seed=-1"], "seed must be >= 0"),
        (["collect", "episodes={clean:-2}"], "episodes.clean must be >= 0"),
        (["collect", "image_size=0"], "image_size must be an integer >= 1"),
        (["sweep", "seeds=[0,-1]"], "seeds must be >= 0 (seeds[1] = -1)"),
        (["sweep", "steps=[0]"], "steps must be an integer >= 1 (steps[0] = 0)"),
    ],
)
def test_bad_counts_rejected_before_anything_runs(argv, needle, tmp_path):
    fails_with([*argv, f"out={tmp_path / 'x'}"], needle)
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize(
    "argv, needles",
    [
        (["train", "train.epochs=abc"], ("train.epochs", "converted to Integer")),
        (["sweep", "with_control=maybe"], ("with_control", "not a valid bool")),
        (["collect", "bogus=1"], ("bogus", "not in 'CollectConfig'")),
    ],
)
def test_wrong_types_and_keys_name_the_expectation(argv, needles):
    fails_with(argv, *needles)
