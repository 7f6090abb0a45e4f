"""The last stage of every producer of a corpus: validate its shards, draw the episode-level
splits, compute the training split's normalization statistics and write `manifest.json`.

The tabletop collector (`jepax.collect.tabletop`), the single-task collector
(`jepax.collect.single_task`) and LeWM's importer (`jepax.collect.lewm_import`) all end here, so
every corpus has the same manifest whatever wrote its shards.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jepax.data.batch import ACTION_DIM, CHUNK, CHUNK_ACTION_DIM
from jepax.data.corpus import (
    MANIFEST,
    SCHEMA_VERSION,
    SHARD_SUFFIX,
    CorpusError,
    validate_shard,
    write_json_atomic,
)
from jepax.envs.suites import DEFAULT_SUITE
from jepax.state.schema import EE_TOKEN_DIM, OBJ_TOKEN_DIM

SPLITS = ("train", "val", "test")


def check_split(split_fractions) -> np.ndarray:
    """The train / val / test fractions as an array, or ValueError."""
    fr = np.asarray(split_fractions, float)
    if fr.shape != (3,) or np.any(fr < 0) or not np.isclose(fr.sum(), 1.0):
        raise ValueError(f"split must be 3 non-negative fractions summing to 1, got {fr.tolist()}")
    return fr


def merge(out: Path, split_fractions=(0.8, 0.1, 0.1), seed: int = 0, log=print) -> dict:
    """Validate every shard of `out/shards` and write `out/manifest.json`.

    Splits are drawn per configuration (so each configuration appears in every split) with a
    seeded permutation of its episodes; normalization statistics use the training split only.
    """
    out = Path(out)
    files = sorted((out / "shards").glob(f"*{SHARD_SUFFIX}"))
    if not files:
        raise CorpusError(f"{out / 'shards'}: no shards to merge")
    import h5py

    shards, episodes, suites = [], [], set()
    for si, f in enumerate(files):
        info = validate_shard(f)
        suites.add(
            (
                info.get("env", DEFAULT_SUITE),
                int(info.get("action_dim", ACTION_DIM)),
                int(info.get("frameskip", CHUNK)),
                int(info.get("chunk_action_dim", CHUNK_ACTION_DIM)),
            )
        )
        shards.append(
            {
                "file": f"shards/{f.name}",
                "pixels_codec": info.get("pixels_codec", "gzip"),
                "camera": str(info.get("camera", "front")),
                **{
                    k: info[k]
                    for k in (
                        "config",
                        "group",
                        "tier",
                        "k",
                        "sigma_p",
                        "sigma_a",
                        "image_size",
                        "rows",
                        "episodes",
                    )
                },
            }
        )
        with h5py.File(f, "r") as h:
            lens, offs = h["ep_len"][:], h["ep_offset"][:]
            seeds, succ = h["seed"][:], h["success"][:]
        for e in range(len(lens)):
            episodes.append(
                {
                    "shard": si,
                    "index": e,
                    "config": info["config"],
                    "tier": info["tier"],
                    "seed": int(seeds[e]),
                    "length": int(lens[e]),
                    "offset": int(offs[e]),
                    "success": bool(succ[e]),
                }
            )
    if len(suites) != 1:
        raise CorpusError(
            f"{out}: shards of different environments / action layouts "
            f"(env, action_dim, frameskip, chunk width): {sorted(suites)}"
        )
    suite, action_dim, frameskip, chunk_dim = suites.pop()
    configs = sorted({e["config"] for e in episodes})
    sizes = {(s["image_size"]) for s in shards}
    if len(sizes) != 1:
        raise CorpusError(f"{out}: shards have different image sizes {sorted(sizes)}")
    cameras = {s["camera"] for s in shards}
    if len(cameras) != 1:
        raise CorpusError(
            f"{out}: shards rendered by different cameras {sorted(cameras)}; a corpus has one "
            "camera (collect each camera into its own directory)"
        )
    rng = np.random.default_rng(seed)
    fr = check_split(split_fractions)
    for name in configs:
        idx = [i for i, e in enumerate(episodes) if e["config"] == name]
        perm = rng.permutation(idx)
        n_val = int(round(fr[1] * len(idx)))
        n_test = int(round(fr[2] * len(idx)))
        if len(idx) >= 3:  # every split gets at least one episode of each configuration
            n_val, n_test = max(n_val, 1 if fr[1] > 0 else 0), max(n_test, 1 if fr[2] > 0 else 0)
        for j, i in enumerate(perm):
            episodes[i]["split"] = (
                "test" if j < n_test else "val" if j < n_test + n_val else "train"
            )
    norm = _norm_stats(out, shards, episodes)
    manifest = {
        "schema_version": SCHEMA_VERSION,
        "configs": configs,
        "tiers": sorted({e["tier"] for e in episodes}),
        "image_size": sizes.pop(),
        "camera": cameras.pop(),
        "suite": suite,
        "action": {"dim": action_dim, "frameskip": frameskip, "chunk_dim": chunk_dim},
        "seed": seed,
        "counts": {
            "episodes": len(episodes),
            "rows": int(sum(e["length"] for e in episodes)),
            "per_config_tier": _counts(episodes),
            "per_split": {s: sum(e["split"] == s for e in episodes) for s in SPLITS},
        },
        "splits": {s: [i for i, e in enumerate(episodes) if e["split"] == s] for s in SPLITS},
        "shards": shards,
        "episodes": episodes,
        "norm": norm,
    }
    write_json_atomic(out / MANIFEST, manifest)
    log(
        f"merge: {len(episodes)} episodes, {manifest['counts']['rows']} rows in {len(shards)} "
        f"shards -> {out / MANIFEST}"
    )
    return manifest


def _counts(episodes):
    c: dict[str, dict[str, int]] = {}
    for e in episodes:
        c.setdefault(e["config"], {}).setdefault(e["tier"], 0)
        c[e["config"]][e["tier"]] += 1
    return c


NORM_STD_FLOOR = 1e-3
"""Standard deviations below this are floored, so near-constant columns are not blown up."""


def _norm_stats(out: Path, shards, episodes) -> dict:
    """Per-column mean/std of object tokens (occupied slots) and effector tokens, train split."""
    import h5py

    obj_sum = np.zeros(OBJ_TOKEN_DIM)
    obj_sq = np.zeros(OBJ_TOKEN_DIM)
    ee_sum = np.zeros(EE_TOKEN_DIM)
    ee_sq = np.zeros(EE_TOKEN_DIM)
    n_obj = n_ee = 0
    by_shard: dict[int, list[dict]] = {}
    for e in episodes:
        if e["split"] == "train":
            by_shard.setdefault(e["shard"], []).append(e)
    if not by_shard:
        raise CorpusError(f"{out}: the training split is empty; collect more episodes")
    for si, eps in by_shard.items():
        with h5py.File(out / shards[si]["file"], "r") as h:
            cols = {c: h[c][:] for c in ("obj_pos", "obj_rot", "ee_rot", "ee_pos", "ee_open")}
            geom, ext, mask = h["obj_geom"][:], h["obj_extent"][:], h["slot_mask"][:]
        for e in eps:
            r = slice(e["offset"], e["offset"] + e["length"])
            m = mask[e["index"]]
            tok = (
                np.concatenate(
                    [
                        np.broadcast_to(
                            geom[e["index"]][m], (e["length"], m.sum(), geom.shape[-1])
                        ),
                        np.broadcast_to(ext[e["index"]][m], (e["length"], m.sum(), 3)),
                        cols["obj_rot"][r][:, m],
                        cols["obj_pos"][r][:, m],
                    ],
                    axis=-1,
                )
                .reshape(-1, OBJ_TOKEN_DIM)
                .astype(np.float64)
            )
            obj_sum += tok.sum(0)
            obj_sq += (tok**2).sum(0)
            n_obj += len(tok)
            ee = np.concatenate([cols["ee_rot"][r], cols["ee_pos"][r], cols["ee_open"][r]], -1)
            ee_sum += ee.sum(0)
            ee_sq += (ee.astype(np.float64) ** 2).sum(0)
            n_ee += len(ee)

    def finish(s, sq, n):
        if n == 0:  # no occupied slot in the training split (e.g. an agent-only scene)
            return np.zeros_like(s).tolist(), np.ones_like(s).tolist()
        mean = s / n
        std = np.sqrt(np.maximum(sq / n - mean**2, 0.0))
        return mean.tolist(), np.maximum(std, NORM_STD_FLOOR).tolist()

    om, os_ = finish(obj_sum, obj_sq, n_obj)
    em, es = finish(ee_sum, ee_sq, n_ee)
    return {
        "obj_mean": om,
        "obj_std": os_,
        "ee_mean": em,
        "ee_std": es,
        "std_floor": NORM_STD_FLOOR,
        "rows": n_ee,
    }
