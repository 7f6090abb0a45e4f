"""The latents file format: round trip, validation errors that name the problem, the split."""

from __future__ import annotations

import numpy as np
import pytest

from jepax.eval.probes.latents import (
    LatentsFileError,
    episode_positions,
    episode_split,
    load_latents,
    resolve_split,
    save_latents,
)


def _arrays(n_ep: int = 6, length: int = 5, dim: int = 4, a_dim: int = 2) -> dict:
    rng = np.random.default_rng(0)
    n = n_ep * length
    return {
        "z": rng.normal(size=(n, dim)).astype(np.float32),
        "action": rng.normal(size=(n, a_dim)).astype(np.float32),
        "episode": np.repeat(np.arange(n_ep) * 10, length).astype(np.int64),
    }


def _write_raw(path, **arrays) -> str:
    np.savez(path, **arrays)
    return str(path)


def test_round_trip_with_optional_keys(tmp_path):
    a = _arrays()
    n = len(a["z"])
    target = np.arange(n * 3, dtype=np.float32).reshape(n, 3)
    groups = {"pos": [0, 1], "h": [2]}
    split = (a["episode"] >= 40).astype(np.int8)
    p = save_latents(tmp_path / "z", **a, target=target, target_groups=groups, split=split)
    assert p.name == "z.npz" and not list(tmp_path.glob(".*tmp*"))
    lat = load_latents(p)
    np.testing.assert_array_equal(lat.z, a["z"])
    np.testing.assert_array_equal(lat.episode, a["episode"])
    np.testing.assert_array_equal(lat.target, target)
    assert lat.target_groups == groups and lat.split.dtype == np.int8
    assert lat.z.dtype == np.float32 and lat.episode.dtype == np.int64


def test_save_casts_compatible_dtypes(tmp_path):
    a = _arrays()
    p = save_latents(tmp_path / "z.npz", a["z"].astype(np.float64), a["action"], a["episode"] + 0)
    assert load_latents(p).z.dtype == np.float32


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda a: a.pop("action"), r"missing key\(s\) \['action'\]"),
        (lambda a: a.update(z=a["z"].astype(np.float64)), "z must be float32, got float64"),
        (lambda a: a.update(episode=a["episode"].astype(np.int32)), "episode must be int64"),
        (lambda a: a.update(z=a["z"][:, 0]), r"z must have shape \(N, ·\)"),
        (lambda a: a.update(action=a["action"][:-1]), "action has 29 rows but z has N = 30"),
        (lambda a: a["z"].__setitem__((3, 1), np.nan), r"z has NaN/inf values in 1 row"),
        (lambda a: a["episode"].__setitem__(slice(25, 30), 0), r"episode\(s\) \[0\] are not"),
        (lambda a: a.update(bogus=np.zeros(3)), r"unknown key\(s\) \['bogus'\]"),
        (lambda a: a.update(target=np.zeros((30, 2), np.float32)), "come together"),
        (
            lambda a: a.update(target=np.zeros((30, 2), np.float32), target_groups=np.array("{x")),
            "target_groups is not valid JSON",
        ),
        (
            lambda a: a.update(
                target=np.zeros((30, 2), np.float32), target_groups=np.array('{"p": [0, 2]}')
            ),
            r"columns \[2\] outside \[0, 2\)",
        ),
        (
            lambda a: a.update(split=np.r_[np.zeros(7), np.ones(23)].astype(np.int8)),
            r"split changes inside episode\(s\) \[10\]",
        ),
        (lambda a: a.update(split=np.full(30, 2, np.int8)), "split must hold 0"),
    ],
)
def test_load_rejects_bad_files_naming_file_and_field(tmp_path, change, match):
    a = _arrays()
    change(a)
    path = _write_raw(tmp_path / "bad.npz", **a)
    with pytest.raises(LatentsFileError, match=match) as e:
        load_latents(path)
    assert "bad.npz" in str(e.value)


def test_missing_file_and_failed_save_write_nothing(tmp_path):
    with pytest.raises(LatentsFileError, match="no such latents file"):
        load_latents(tmp_path / "nope.npz")
    a = _arrays()
    a["z"][0, 0] = np.inf
    with pytest.raises(LatentsFileError, match="NaN/inf"):
        save_latents(tmp_path / "z.npz", **a)
    assert list(tmp_path.iterdir()) == []


def test_episode_split_is_episode_level_disjoint_and_seeded():
    episode = np.repeat(np.arange(50), np.random.default_rng(1).integers(1, 8, 50))
    s = episode_split(episode, 0.2, seed=3)
    fit_eps, eval_eps = set(episode[s == 0]), set(episode[s == 1])
    assert fit_eps.isdisjoint(eval_eps) and fit_eps | eval_eps == set(range(50))
    assert len(eval_eps) == 10
    np.testing.assert_array_equal(s, episode_split(episode, 0.2, seed=3))
    assert not np.array_equal(s, episode_split(episode, 0.2, seed=4))
    # Never an empty side, even at extreme fractions.
    assert set(episode_split(np.array([0, 0, 1]), 0.01, 0)) == {0, 1}


def test_resolve_split_prefers_the_file_and_reports_counts(tmp_path):
    a = _arrays()
    split = (a["episode"] == 20).astype(np.int8)
    lat = load_latents(save_latents(tmp_path / "z", **a, split=split))
    s, info = resolve_split(lat, 0.5, seed=0)
    np.testing.assert_array_equal(s, split)
    assert info == {
        "source": "file",
        "fit_episodes": 5,
        "eval_episodes": 1,
        "fit_rows": 25,
        "eval_rows": 5,
    }
    lat = load_latents(save_latents(tmp_path / "y", **a, split=np.zeros(30, np.int8)))
    with pytest.raises(LatentsFileError, match="0 evaluation episodes"):
        resolve_split(lat, 0.5, 0)


def test_episode_positions():
    pos, length = episode_positions(np.array([7, 7, 7, 2, 2, 9]))
    np.testing.assert_array_equal(pos, [0, 1, 2, 0, 1, 0])
    np.testing.assert_array_equal(length, [3, 3, 3, 2, 2, 1])
