"""`jepax collect suite=<env>`: a corpus from a single-task env (LeWM's pusht, tworoom, cube,
reacher, or any `jepax.envs.single_task.SingleTaskSuite`).

    jepax collect suite=tworoom preset=tiny out=data/tworoom
    jepax collect suite=cube preset=paper out=/data/cube workers=16

We step the gymnasium envs ourselves (stable-worldmodel 0.1.1's `World.collect` drops the reset
frame, misaligns the last action, and its Lance writer breaks EGL rendering) and write ordinary
jepax shards, so the corpus is read by every training, probe and planning tool unchanged.

An episode runs the collection policy (`LeWMEnv.policies`: LeWM's own where it runs here; the
suite's `collect_defaults` unless the command line says) for at most `episode_steps` env steps.
Every `frameskip`-th state becomes a corpus row (one model step, LeWM's frameskip 5): its frame,
its privileged tokens (the suite's `privileged` mapping; for LeWM's envs the same column mapping
as `jepax import-lewm`, `jepax.envs.lewm.base.privileged_episode`) and the `frameskip` env actions
that lead to the next row, time-major (row width frameskip x A; zeros on the last row), exactly
the layout `jepax import-lewm` writes. With `stop_on_success` an episode ends at the first row
whose state satisfies the env's `terminated` (Two-Room's and Cube's experts stop at their goal,
as in LeWM's collection); without it the policy gets a new goal (`LeWMEnv.next_goal`) and goes
on, which keeps episodes long enough for the probes' 20-step rollouts. Shard attributes carry
`env`, `action_dim`, `frameskip`, `chunk_action_dim`, `policy` and `noise`.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from jepax.collect.lewm_import import episode_record, shard_attrs
from jepax.collect.merge import check_split, merge
from jepax.conf import DEFAULT_PRESET
from jepax.data.corpus import (
    SHARD_SUFFIX,
    CorpusError,
    pixel_filter,
    validate_shard,
    write_json_atomic,
    write_shard,
)
from jepax.data.plan import check_shard_plan, claim
from jepax.envs.suites import Suite
from jepax.locks import DirLock


@dataclass
class LeWMCollectConfig:
    """`jepax collect suite=<env>`; sizes per preset in conf/collect_single_task/*.yaml."""

    suite: str = "tworoom"
    """A single-task suite: pusht | tworoom | cube | reacher, or a registered one
    (`jepax.envs.suites.known_suites()`)."""
    preset: str = DEFAULT_PRESET
    """smoke | tiny | paper: sizes only."""
    out: str | None = None
    """Corpus directory (default: a new directory under runs/)."""
    episodes: int = 100
    """Episodes to collect."""
    episode_steps: int | None = None
    """Max env steps per episode (default: the suite's `collect_defaults`)."""
    frameskip: int = 5
    """Env steps per corpus row (LeWM's frameskip / action block)."""
    image_size: int = 64
    """Frame side: 64 on CPU, 224 in LeWM's configs (the paper preset)."""
    codec: str = "gzip"
    """Frame codec of the shards: gzip | lz4 (needs hdf5plugin) | none."""
    policy: str | None = None
    """Collection policy (default: the suite's, `collect_defaults`; LeWM's for its envs)."""
    noise: float | None = None
    """Gaussian action-noise std added to an expert's actions (default: `collect_defaults`)."""
    stop_on_success: bool | None = None
    """End an episode at the first row where the env reports success (default:
    `collect_defaults`)."""
    episodes_per_shard: int = 50
    workers: int = 2
    """Collection processes."""
    seed: int = 0
    split: list[float] = field(default_factory=lambda: [0.8, 0.1, 0.1])
    """Episode-level train / val / test fractions."""
    fresh: bool = False
    """Replace a corpus of another collection plan in `out` instead of refusing."""


@dataclass
class _Job:
    suite: Suite
    part: int
    episodes: list[int]
    seeds: list[int]
    path: str
    steps: int
    frameskip: int
    image_size: int
    policy: str
    noise: float
    stop_on_success: bool
    attrs: dict
    codec: str = "gzip"


def check_single_task(suite: Suite, cfg: LeWMCollectConfig) -> None:
    """CorpusError unless `suite` is the config's and has a single-task collector."""
    if suite.name != cfg.suite:
        raise CorpusError(f"the config collects suite {cfg.suite!r}, not {suite.name!r}")
    if suite.collect_defaults is None:
        raise CorpusError(f"suite {suite.name!r} is not collected by the single-task collector")


def resolved(cfg: LeWMCollectConfig, suite: Suite) -> LeWMCollectConfig:
    """`cfg` with the per-environment defaults of `suite` (the config's) filled in, checked."""
    check_single_task(suite, cfg)
    d = suite.collect_defaults
    policy, noise, steps, stop = d.policy, d.noise, d.episode_steps, d.stop_on_success
    c = LeWMCollectConfig(**{**cfg.__dict__})
    pixel_filter(c.codec)  # an unknown codec, or lz4 without hdf5plugin: before any write
    c.policy = c.policy or policy
    c.noise = noise if c.noise is None else c.noise
    c.episode_steps = c.episode_steps or steps
    c.stop_on_success = stop if c.stop_on_success is None else c.stop_on_success
    if c.episodes < 3:
        raise CorpusError(f"episodes must be >= 3 (train/val/test splits), got {c.episodes}")
    if c.frameskip < 1 or c.episode_steps < c.frameskip:
        raise CorpusError(
            f"need frameskip >= 1 and episode_steps >= frameskip, got {c.frameskip}, "
            f"{c.episode_steps}"
        )
    return c


def episode_seed(base: int, seed_key: int, index: int) -> int:
    """The seed of episode `index` of a suite whose `seed_key` keys the stream."""
    return int(np.random.SeedSequence([base, seed_key, index]).generate_state(1)[0])


def record_episode(env, seed: int, job: _Job) -> dict:
    """Run one episode in `env` (the job's suite's env) and return its shard record."""
    suite = job.suite
    env.reset(seed)
    rng = np.random.default_rng(seed)
    act = env.make_policy(job.policy, rng, job.noise)
    f = job.frameskip
    frames, states, actions = [env.frame()], [suite.record(env)], []
    success = env_done = False
    for _ in range(job.steps // f):
        for _ in range(f):
            a = np.clip(np.asarray(act(), np.float32).reshape(env.action_dim), -1.0, 1.0)
            actions.append(a)
            env_done |= env.step(a)
        frames.append(env.frame())
        states.append(suite.record(env))
        success |= env_done
        if env_done and job.stop_on_success:
            break
        if env_done:  # a new goal for the policy, from this state on
            env.next_goal(int(rng.integers(2**31)))
        env_done = False
    m = len(frames)
    chunks = np.zeros((m, f * env.action_dim), np.float32)
    chunks[:-1] = np.asarray(actions, np.float32).reshape(m - 1, f * env.action_dim)
    return episode_record(
        suite.privileged(states),
        np.stack(frames),
        chunks,
        seed=seed,
        success=success,
        goal={"policy": job.policy, "noise": job.noise},
    )


def _run_job(job: _Job) -> tuple[str, int, float]:
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    torch.set_num_threads(1)
    t0 = time.time()
    env = job.suite.make_env(image_size=job.image_size, seed=job.seeds[0])
    try:
        records = [record_episode(env, s, job) for s in job.seeds]
    finally:
        env.close()
    write_shard(Path(job.path), records, job.attrs, codec=job.codec)
    return job.path, sum(len(r["action"]) for r in records), time.time() - t0


def collect_lewm(cfg: LeWMCollectConfig, suite: Suite, log=print) -> Path:
    """Collect, shard and merge a corpus of `suite` (the config's `cfg.suite`, resolved by the
    command layer); returns the corpus directory.

    Raises:
        CorpusError: bad settings, or `out` holds a corpus of another plan (see
            `jepax.data.plan`); nothing is written then.
        LockedError: another process is writing `out`.
    """
    c = resolved(cfg, suite)
    policies = suite.policies
    if c.policy not in policies:
        raise CorpusError(f"{c.suite} policies are {policies}, got policy={c.policy!r}")
    try:
        check_split(c.split)
    except ValueError as e:
        raise CorpusError(str(e)) from None
    out = Path(c.out)
    with DirLock(out, "collect-0of1"):
        plan = claim(out, dict(c.__dict__), c.fresh, log)
        return _collect(c, suite, out, plan, log)


def _collect(c: LeWMCollectConfig, suite: Suite, out: Path, plan: str, log) -> Path:
    shard_dir = out / "shards"
    shard_dir.mkdir(parents=True, exist_ok=True)
    for stale in shard_dir.glob("*.tmp"):
        stale.unlink()
    write_json_atomic(out / "collect_config.json", c.__dict__)
    tier = "expert" if c.policy == "expert" else c.policy
    config = suite.corpus_config
    attrs = shard_attrs(
        c.suite,
        tier,
        c.image_size,
        c.frameskip,
        "from_row",
        sigma_a=c.noise,
        action_dim=suite.action_dim,
        config=config,
        group=suite.corpus_group,
        policy=c.policy,
        noise=float(c.noise),
        source="jepax collect",
    )
    attrs["plan"] = plan
    jobs = []
    for part, start in enumerate(range(0, c.episodes, c.episodes_per_shard)):
        idx = list(range(start, min(start + c.episodes_per_shard, c.episodes)))
        path = shard_dir / f"{config}__{tier}__{part:04d}{SHARD_SUFFIX}"
        jobs.append(
            _Job(
                suite,
                part,
                idx,
                [episode_seed(c.seed, suite.seed_key, i) for i in idx],
                str(path),
                c.episode_steps,
                c.frameskip,
                c.image_size,
                c.policy,
                float(c.noise),
                bool(c.stop_on_success),
                attrs,
                c.codec,
            )
        )
    todo = []
    for job in jobs:
        p = Path(job.path)
        if p.exists():
            try:
                validate_shard(p)
            except CorpusError:
                p.unlink()  # damaged after it was written: collect it again
            else:
                check_shard_plan(p, plan)
                continue  # resume: a shard under its final name is whole
        todo.append(job)
    log(
        f"collect {c.suite}: {c.episodes} episodes ({c.policy} policy, noise {c.noise}, "
        f"<= {c.episode_steps} steps, frameskip {c.frameskip}, {c.image_size} px) in "
        f"{len(jobs)} shards, {len(jobs) - len(todo)} already done"
    )
    t0 = time.time()
    rows = 0
    if todo:
        workers = max(1, min(c.workers, len(todo)))
        if workers == 1:
            results = map(_run_job, todo)
        else:
            pool = mp.get_context("spawn").Pool(workers)
            results = pool.imap_unordered(_run_job, todo)
        try:
            for path, n, dt in results:
                rows += n
                log(f"  {Path(path).name}: {n} rows in {dt:.1f}s")
        except BaseException:  # an error or a stop signal: do not wait for the other jobs
            if workers > 1:
                pool.terminate()
            raise
        if workers > 1:
            pool.close()
            pool.join()
    dt = time.time() - t0
    n_new = sum(len(j.episodes) for j in todo)
    if n_new:
        log(f"collect {c.suite}: {n_new} episodes in {dt:.1f}s ({n_new / dt * 3600:.0f} ep/h)")
    merge(out, split_fractions=tuple(c.split), seed=c.seed, log=log)
    return out
