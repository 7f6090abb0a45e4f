"""Corpus generation: calibrate, collect shards in parallel processes, merge into a manifest.

Work is split into jobs of at most `episodes_per_shard` episodes of one (configuration, tier).
A process handles jobs[shard_index::shard_count], so a cluster array job runs the same code with
its own index; locally a pool of `workers` processes shares the jobs. A job whose shard already
exists is skipped, which makes an interrupted collection resume where it stopped. The merge step
validates every shard and writes `manifest.json` (episode table, splits, normalization).
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jepax.data.batch import ACTION_DIM, CHUNK, CHUNK_ACTION_DIM
from jepax.data.calibrate import TIERS, Calibration, load_or_calibrate
from jepax.data.corpus import (
    MANIFEST,
    SCHEMA_VERSION,
    SHARD_SUFFIX,
    CorpusError,
    pixel_filter,
    validate_shard,
    write_json_atomic,
    write_shard,
)
from jepax.data.plan import PLAN_FILE, check_shard_plan, claim
from jepax.envs.suites import DEFAULT_SUITE
from jepax.locks import DirLock
from jepax.state.schema import EE_TOKEN_DIM, OBJ_TOKEN_DIM

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class Job:
    config: str
    tier: str
    part: int
    first: int  # index of the job's first episode within (config, tier)
    count: int
    k: float
    seed: int
    image_size: int
    camera: str
    codec: str = "gzip"

    @property
    def filename(self) -> str:
        return f"{self.config}__{self.tier}__{self.part:04d}{SHARD_SUFFIX}"


def episode_seed(seed: int, config: str, tier: str, index: int) -> int:
    """Deterministic per-episode seed, independent of how jobs are split across processes."""
    key = [seed, *map(ord, config), 0, *map(ord, tier), 0, index]
    return int(np.random.SeedSequence(key).generate_state(1, np.uint64)[0] >> np.uint64(1))


def make_jobs(cfg, calibrations: dict[tuple[str, str], Calibration]) -> list[Job]:
    from jepax.envs.tabletop.tasks import get_config

    jobs = []
    for name in cfg.configs:
        group = get_config(name).group
        for tier, n in cfg.episodes.items():
            if n == 0:  # a tier left out (e.g. episodes={clean:8,band:0,...}): not calibrated
                continue
            k = calibrations[(group, tier)].k if TIERS[tier] is not None else 0.0
            for part, first in enumerate(range(0, n, cfg.episodes_per_shard)):
                jobs.append(
                    Job(
                        name,
                        tier,
                        part,
                        first,
                        min(cfg.episodes_per_shard, n - first),
                        k,
                        cfg.seed,
                        cfg.image_size,
                        cfg.camera,
                        getattr(cfg, "codec", "gzip"),
                    )
                )
    return jobs


def run_job(job: Job, shard_dir: str, plan: str = "") -> tuple[str, int, float]:
    """Collect one job's episodes and write its shard (recording `plan`, the collection plan's
    fingerprint, and the job). Returns (file, episodes, seconds)."""
    os.environ.setdefault("LP_NUM_THREADS", "1")  # one llvmpipe thread per process (SIM-NOTES)
    from jepax.data.noise import NoiseLevel
    from jepax.envs.tabletop.env import TabletopEnv
    from jepax.envs.tabletop.rollout import run_episode
    from jepax.envs.tabletop.tasks import FAMILIES, get_config
    from jepax.state.schema import GEOM_DIM, NUM_SLOTS
    from jepax.state.sdf import asset_descriptor

    t0 = time.time()
    cfg = get_config(job.config)
    env = TabletopEnv(cfg.asset_names, image_size=job.image_size, camera=job.camera)
    level = NoiseLevel.from_k(job.k)
    geom = np.zeros((NUM_SLOTS, GEOM_DIM), np.float32)
    extent = np.zeros((NUM_SLOTS, 3), np.float32)
    for i, a in enumerate(cfg.assets):
        geom[i] = asset_descriptor(a.name)
        extent[i] = a.half_extents
    episodes = []
    for i in range(job.first, job.first + job.count):
        seed = episode_seed(job.seed, job.config, job.tier, i)
        rng = np.random.default_rng(seed)
        scenario = cfg.sample(rng)
        ep = run_episode(cfg, env, scenario, level, rng, render=True)
        sub = np.full(len(FAMILIES), -1, np.int8)
        for fam, ok in ep.subtask_success.items():
            sub[FAMILIES.index(fam)] = int(ok)
        episodes.append(
            {
                "pixels": ep.pixels,
                "action": ep.action.reshape(ep.rows, -1),
                "obj_pos": ep.obj_pos,
                "obj_rot": ep.obj_rot,
                "ee_rot": ep.ee_rot,
                "ee_pos": ep.ee_pos,
                "ee_open": ep.ee_open,
                "subtask": ep.subtask,
                "qpos": ep.qpos,
                "qvel": ep.qvel,
                "sim_state": ep.sim_state,
                "seed": seed,
                "success": ep.success,
                "subtask_success": sub,
                "slot_mask": ep.slot_mask,
                "obj_geom": geom,
                "obj_extent": extent,
                "goal": json.dumps({k: np.asarray(v).tolist() for k, v in scenario.goal.items()}),
            }
        )
    env.close()
    attrs = {
        "config": job.config,
        "group": cfg.group,
        "tier": job.tier,
        "k": job.k,
        "sigma_p": level.sigma_p,
        "sigma_a": level.sigma_a,
        "image_size": job.image_size,
        "camera": job.camera,
        "asset_names": json.dumps(list(cfg.asset_names)),
        "families": json.dumps(list(FAMILIES)),
        "plan": plan,
        "job": json.dumps(dataclasses.asdict(job)),
    }
    write_shard(Path(shard_dir) / job.filename, episodes, attrs, codec=job.codec)
    return job.filename, job.count, time.time() - t0


def collect(cfg, log=print) -> Path:
    """Run the collection stages of `cfg` (a `CollectConfig`) and return the corpus directory."""
    out = Path(cfg.out)
    if cfg.stage not in ("all", "calibrate", "collect", "merge"):
        raise ValueError(f"stage must be all, calibrate, collect or merge, got {cfg.stage!r}")
    check_split(cfg.split)
    pixel_filter(cfg.codec)  # an unknown codec, or lz4 without hdf5plugin: before any write
    unknown_tiers = [t for t in cfg.episodes if t not in TIERS]
    if unknown_tiers:
        raise ValueError(f"unknown noise tiers {unknown_tiers}; known tiers: {list(TIERS)}")
    if cfg.fresh and cfg.shard_count > 1:
        raise ValueError(
            "fresh=true in an array job would delete the other parts' shards; clear the corpus "
            "once first (`jepax collect ... stage=calibrate fresh=true`)"
        )
    part = f"collect-{cfg.shard_index}of{cfg.shard_count}" if cfg.stage != "merge" else "merge"
    with DirLock(out, part):
        if cfg.stage == "merge":  # after an array job: the split its plan recorded
            split, seed = cfg.split, cfg.seed
            if (out / PLAN_FILE).is_file():
                recorded = json.loads((out / PLAN_FILE).read_text())
                split, seed = recorded.get("split", split), recorded.get("seed", seed)
            merge(out, split_fractions=tuple(split), seed=seed, log=log)
            return out
        plan = claim(out, dataclasses.asdict(cfg), cfg.fresh, log)
        return _collect(cfg, out, plan, log)


def _collect(cfg, out: Path, plan: str, log) -> Path:
    from jepax.envs.tabletop.tasks import get_config

    shard_dir = out / "shards"
    shard_dir.mkdir(parents=True, exist_ok=True)
    groups: dict[str, list[str]] = {}
    for name in cfg.configs:
        groups.setdefault(get_config(name).group, []).append(name)
    # stage is all | calibrate | collect here (merge alone never gets this far)
    noisy = [t for t, n in cfg.episodes.items() if n > 0 and TIERS[t] is not None]
    cal_path = Path(cfg.calibration.file) if cfg.calibration.file else out / "calibration.json"
    cals = load_or_calibrate(
        cal_path,
        groups,
        noisy,
        cfg.calibration.episodes,
        cfg.calibration.max_iters,
        cfg.seed,
        (cfg.calibration.k_min, cfg.calibration.k_max),
        log=log,
        workers=cfg.workers,
    )
    if cfg.stage == "calibrate":
        log(f"calibration written to {cal_path}")
        return out
    jobs = make_jobs(cfg, cals)
    mine = jobs[cfg.shard_index :: cfg.shard_count]
    done = [j for j in mine if (shard_dir / j.filename).exists()]
    for j in done:  # reuse only shards of this plan (resume stays exact)
        check_shard_plan(shard_dir / j.filename, plan)
    todo = [j for j in mine if j not in done]
    for stale in shard_dir.glob("*.tmp"):
        stale.unlink()  # a half-written shard of an interrupted run
    log(
        f"collect: {len(todo)} of {len(mine)} jobs to run ({len(mine) - len(todo)} done), "
        f"{sum(j.count for j in todo)} episodes, {cfg.workers} worker(s) -> {shard_dir}"
    )
    _run_jobs(todo, shard_dir, cfg.workers, log, plan)
    if cfg.stage == "all":
        merge(out, split_fractions=tuple(cfg.split), seed=cfg.seed, log=log)
    return out


def _run_jobs(jobs: list[Job], shard_dir: Path, workers: int, log, plan: str = "") -> None:
    from tqdm import tqdm

    if not jobs:
        return
    t0 = time.time()
    n_eps = 0
    bar = tqdm(total=sum(j.count for j in jobs), unit="ep", desc="collect", mininterval=2.0)
    if workers <= 1:
        results = (run_job(j, str(shard_dir), plan) for j in jobs)
        for _, n, _ in results:
            n_eps += n
            bar.update(n)
    else:
        ctx = mp.get_context("spawn")  # EGL contexts do not survive fork
        with ctx.Pool(workers) as pool:
            args = [(j, str(shard_dir), plan) for j in jobs]
            for _, n, _ in pool.imap_unordered(_run_job_star, args):
                n_eps += n
                bar.update(n)
    bar.close()
    dt = time.time() - t0
    log(f"collect: {n_eps} episodes in {dt:.1f}s ({3600 * n_eps / max(dt, 1e-9):.0f} episodes/h)")


def _run_job_star(args):
    return run_job(*args)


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
