"""The corpus on disk: `jepax collect` end to end, round trips, and bad input."""

import json
import shutil

import h5py
import numpy as np
import pytest

from jepax.cli import main
from jepax.data.corpus import CorpusError, read_manifest, validate_shard
from jepax.data.windows import WindowDataset, derangement
from jepax.envs.tabletop.env import TabletopEnv
from jepax.envs.tabletop.tasks import get_config
from jepax.state.schema import NUM_SLOTS, OBJ_TOKEN_DIM


def test_collect_writes_manifest_and_shards(smoke_corpus):
    m = read_manifest(smoke_corpus)
    assert m["configs"] == sorted(
        ["push-block", "pick-place-block", "stack-block-on-book", "topple-can"]
    )
    assert m["counts"]["episodes"] == 4 * (3 + 1)
    assert set(m["tiers"]) == {"clean", "band"}
    assert m["suite"] == "tabletop" and m["action"] == {"dim": 5, "frameskip": 5, "chunk_dim": 25}
    ids = [i for s in ("train", "val", "test") for i in m["splits"][s]]
    assert sorted(ids) == list(range(len(m["episodes"]))), "splits partition the episodes"
    assert len(m["norm"]["obj_mean"]) == OBJ_TOKEN_DIM
    cal = json.loads((smoke_corpus / "calibration.json").read_text())
    assert set(cal) == {
        "pushing/band",
        "grasp_move_place/band",
        "stacking/band",
        "righting_toppling/band",
    }
    for s in m["shards"]:
        info = validate_shard(smoke_corpus / s["file"])
        assert info["image_size"] == 32


def test_rerun_resumes_without_recollecting(smoke_corpus, tmp_path, capsys):
    out = tmp_path / "c"
    shutil.copytree(smoke_corpus, out)
    first = next((out / "shards").glob("*.h5"))
    first.unlink()  # as if the run had been interrupted before this shard
    (out / "shards" / "junk.h5.tmp").write_bytes(b"half-written")
    before = {p.name: p.stat().st_mtime_ns for p in (out / "shards").glob("*.h5")}
    main(["collect", "preset=smoke", f"out={out}"])
    text = capsys.readouterr().out
    assert "1 of 8 jobs to run" in text
    after = {p.name: p.stat().st_mtime_ns for p in (out / "shards").glob("*.h5")}
    assert first.name in after and not (out / "shards" / "junk.h5.tmp").exists()
    assert all(after[n] == t for n, t in before.items()), "finished shards are not rewritten"


def test_window_action_produces_next_row(smoke_corpus):
    """Restoring row r and applying the window's action chunk reproduces row r + 1."""
    ds = WindowDataset(smoke_corpus, "train", history=3)
    m = ds.manifest
    for i in (0, len(ds) // 2, len(ds) - 1):
        j, r = ds.index[i]
        e = m["episodes"][ds.episode_ids[j]]
        cfg = get_config(e["config"])
        env = TabletopEnv(cfg.asset_names, image_size=m["image_size"])
        with h5py.File(smoke_corpus / m["shards"][e["shard"]]["file"], "r") as h:
            row = e["offset"] + r
            env.set_state(h["sim_state"][row])
            np.testing.assert_array_equal(env.render(), h["pixels"][row], "restore renders the row")
            item = ds[i]
            env.step_chunk(item["action"][0].numpy().reshape(5, 5))
            np.testing.assert_allclose(env.get_state(), h["sim_state"][row + 1], atol=1e-9)
            np.testing.assert_array_equal(env.render(), h["pixels"][row + 1])
            np.testing.assert_array_equal(item["pixels"][1].numpy(), h["pixels"][row + 1])
        env.close()


def test_windows_stay_inside_one_episode_and_split(smoke_corpus):
    m = read_manifest(smoke_corpus)
    for split in ("train", "val", "test"):
        ds = WindowDataset(smoke_corpus, split, history=3)
        allowed = set(m["splits"][split])
        for i in range(len(ds)):
            j, r = ds.index[i]
            e = m["episodes"][ds.episode_ids[j]]
            assert ds.episode_ids[j] in allowed
            assert r + ds.T <= e["length"]


def test_window_item_layout_and_masks(smoke_corpus):
    ds = WindowDataset(smoke_corpus, "train", history=3)
    item = ds[0]
    assert item["pixels"].shape == (4, 32, 32, 3)
    assert item["action"].shape == (3, 25)
    assert item["obj_tokens"].shape == (4, NUM_SLOTS, OBJ_TOKEN_DIM)
    assert item["pose_target"].shape == (4, 85)
    mask = item["slot_mask"].numpy()
    assert mask.sum() in (1, 2) and bool((item["obj_tokens"][:, ~mask] == 0).all())
    assert item["pose_mask"].sum() == 12 * mask.sum() + 13


def test_shuffle_partner_is_a_fixed_derangement(smoke_corpus):
    a = WindowDataset(smoke_corpus, "train", partner_seed=7)
    b = WindowDataset(smoke_corpus, "train", partner_seed=7)
    np.testing.assert_array_equal(a.partner, b.partner)
    ok = a.partner >= 0
    assert not np.any(a.partner[ok] == np.flatnonzero(ok)), "no episode is its own partner"
    plain = WindowDataset(smoke_corpus, "train")
    i = 0
    true, mixed = plain[i], a[i]
    np.testing.assert_array_equal(true["pixels"], mixed["pixels"])
    np.testing.assert_array_equal(true["action"], mixed["action"])
    assert not np.allclose(true["obj_tokens"], mixed["obj_tokens"])


def test_derangement_has_no_fixed_point():
    rng = np.random.default_rng(0)
    for n in (2, 3, 10, 257):
        p = derangement(n, rng)
        assert sorted(p) == list(range(n)) and not np.any(p == np.arange(n))
    with pytest.raises(ValueError):
        derangement(1, rng)


def test_truncated_shard_is_detected(smoke_corpus, tmp_path):
    shard = next((smoke_corpus / "shards").glob("*.h5"))
    bad = tmp_path / shard.name
    data = shard.read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorpusError, match=shard.name):
        validate_shard(bad)


def test_missing_column_and_schema_mismatch(smoke_corpus, tmp_path):
    shard = next((smoke_corpus / "shards").glob("*.h5"))
    bad = tmp_path / "bad.h5"
    shutil.copy(shard, bad)
    with h5py.File(bad, "a") as h:
        del h["qvel"]
    with pytest.raises(CorpusError, match="qvel"):
        validate_shard(bad)
    shutil.copy(shard, bad)
    with h5py.File(bad, "a") as h:
        h.attrs["schema_version"] = 99
    with pytest.raises(CorpusError, match="schema_version"):
        validate_shard(bad)


def test_missing_manifest_is_a_clear_error(tmp_path):
    with pytest.raises(CorpusError, match="manifest.json"):
        WindowDataset(tmp_path)


def test_unknown_configuration_is_rejected(tmp_path):
    with pytest.raises(SystemExit, match="unknown configurations"):
        main(["collect", "preset=smoke", f"out={tmp_path}", "configs=[push-piano]"])


def test_a_tier_of_zero_episodes_is_left_out_not_looked_up():
    """`episodes={clean:8,band:0,...}`: the zero tiers are not calibrated, so no job may ask
    for their calibration (it raised KeyError ('pushing', 'band'))."""
    from types import SimpleNamespace

    from jepax.collect.tabletop import make_jobs

    cfg = SimpleNamespace(
        configs=["push-block"],
        episodes={"clean": 3, "band": 0, "s50": 0},
        episodes_per_shard=2,
        seed=0,
        image_size=32,
        camera="front",
    )
    jobs = make_jobs(cfg, {})
    assert [(j.tier, j.count) for j in jobs] == [("clean", 2), ("clean", 1)]


def _small_corpus(out, *extra):
    main(
        [
            "collect",
            "preset=smoke",
            f"out={out}",
            "configs=[push-block]",
            "episodes={clean:2}",
            "split=[0.5,0.5,0.0]",
            *extra,
        ]
    )
    return out


@pytest.mark.parametrize("codec", ["lz4", "none"])
def test_frame_codecs_store_the_same_frames(codec, tmp_path):
    """codec=lz4 / none write what gzip writes, bit for bit once read; each shard and the
    manifest record the codec; the bytes on disk differ."""
    pytest.importorskip("hdf5plugin") if codec == "lz4" else None
    ref = _small_corpus(tmp_path / "gzip")
    other = _small_corpus(tmp_path / codec, f"codec={codec}")
    a, b = WindowDataset(ref, "train"), WindowDataset(other, "train")
    assert len(a) == len(b) > 0
    for i in range(len(a)):
        assert np.array_equal(a[i]["pixels"].numpy(), b[i]["pixels"].numpy())
    shards = read_manifest(other)["shards"]
    assert {s["pixels_codec"] for s in shards} == {codec}
    assert {s["pixels_codec"] for s in read_manifest(ref)["shards"]} == {"gzip"}
    with h5py.File(other / shards[0]["file"]) as f:
        assert f.attrs["pixels_codec"] == codec
        assert f["pixels"].compression is None or codec == "lz4"
    size = lambda d: sum(p.stat().st_size for p in (d / "shards").glob("*.h5"))  # noqa: E731
    assert size(other) != size(ref)


def test_unknown_codec_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises((SystemExit, ValueError), match="codec must be one of gzip, lz4, none"):
        main(["collect", "preset=smoke", f"out={tmp_path / 'c'}", "codec=zstd"])
    assert not (tmp_path / "c").exists()
