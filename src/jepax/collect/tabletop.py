"""Corpus generation: calibrate, collect shards in parallel processes, merge into a manifest.

Work is split into jobs of at most `episodes_per_shard` episodes of one (configuration, tier).
A process handles jobs[shard_index::shard_count], so a cluster array job runs the same code with
its own index; locally a pool of `workers` processes shares the jobs. A job whose shard already
exists is skipped, which makes an interrupted collection resume where it stopped. The merge step
(`jepax.collect.merge`) validates every shard and writes `manifest.json` (episode table, splits,
normalization).

The tabletop env modules (MuJoCo) are imported inside the functions that step them: a spawned
worker imports this module first and sets LP_NUM_THREADS before MuJoCo comes in (`run_job`).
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

from jepax.collect.calibrate import TIERS, Calibration, load_or_calibrate
from jepax.collect.merge import check_split, merge
from jepax.data.corpus import SHARD_SUFFIX, pixel_filter, write_shard
from jepax.data.noise import NoiseLevel
from jepax.data.plan import PLAN_FILE, check_shard_plan, claim
from jepax.locks import DirLock
from jepax.state.schema import GEOM_DIM, NUM_SLOTS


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
    os.environ.setdefault(
        "LP_NUM_THREADS", "1"
    )  # one llvmpipe thread per process: workers, not threads, scale
    from jepax.envs.tabletop.assets import asset_descriptor
    from jepax.envs.tabletop.env import TabletopEnv
    from jepax.envs.tabletop.rollout import run_episode
    from jepax.envs.tabletop.tasks import FAMILIES, get_config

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
    from jepax.envs.tabletop.scene import CAMERAS

    cameras = [c.name for c in CAMERAS]
    if cfg.camera not in cameras:
        raise ValueError(
            f"camera must be one of {cameras} (jepax.envs.tabletop.scene), got {cfg.camera!r}"
        )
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
