"""Structured config of `jepax collect` (values per preset live in conf/collect/*.yaml)."""

from __future__ import annotations

from dataclasses import dataclass, field

from jepax.conf import DEFAULT_PRESET


@dataclass
class CalibrationConfig:
    episodes: int = 20
    """Episodes per evaluation of a candidate k (shared seeds across candidates)."""
    max_iters: int = 8
    """Bisection steps in log k before the closest k found is kept."""
    k_min: float = 0.1
    """Lower end of the bisection bracket on the noise factor k."""
    k_max: float = 100.0
    """Upper end of the bracket (k = 1 is the paper's sigma_p = 3.84 mm, sigma_a = 0.1)."""
    file: str | None = None
    """Where calibration results are saved and reused (default: <out>/calibration.json)."""


@dataclass
class CollectConfig:
    suite: str = "tabletop"
    """tabletop (this config), or a single-task suite: LeWM's pusht | tworoom | cube | reacher
    or any other registered one (`jepax.collect.single_task.LeWMCollectConfig`)."""
    preset: str = DEFAULT_PRESET
    """smoke | tiny | paper: sizes only, never code paths."""
    out: str | None = None
    """Corpus directory (default: a new directory under runs/)."""
    configs: list[str] = field(default_factory=list)
    """Configuration names (see `jepax.envs.tabletop.tasks.REGISTRY`); empty means all."""
    episodes: dict[str, int] = field(default_factory=dict)
    """Episodes per configuration for each noise tier (clean, band, s50, s20, s0)."""
    episodes_per_shard: int = 25
    """Episodes per shard (one shard per (configuration, tier, part) job)."""
    image_size: int = 64
    """Rendered frame side: 64 for CPU runs, 224 for the paper."""
    camera: str = "front"
    """front (the default) | workspace (aimed at the working volume, ~1.5x the object pixels;
    `jepax.envs.tabletop.framing`) | side. Part of the corpus identity."""
    codec: str = "gzip"
    """Frame codec of the shards: gzip | lz4 (needs hdf5plugin) | none
    (``jepax.data.corpus.PIXEL_CODECS``)."""
    seed: int = 0
    """Base seed; every episode's seed is derived from it, its configuration, tier and index."""
    workers: int = 2
    """Local collection processes (both cores by default)."""
    shard_index: int = 0
    """This process's index among `shard_count` (cluster array jobs); jobs[index::count]."""
    shard_count: int = 1
    stage: str = "all"
    """all | calibrate | collect | merge. `calibrate` only fits and saves k; array jobs run
    `collect` (calibrating first if needed); one final `merge` writes the manifest."""
    split: list[float] = field(default_factory=lambda: [0.8, 0.1, 0.1])
    """Episode-level train/val/test fractions (drawn per configuration)."""
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    fresh: bool = False
    """Replace a corpus of another collection plan in `out` (its shards, manifest, plan and
    calibration) instead of refusing; without it an interrupted collection resumes."""


@dataclass
class ExpertsConfig:
    """`jepax experts`: measure the scripted experts."""

    out: str | None = None
    """Directory for experts.json (default: a new directory under runs/)."""
    configs: list[str] = field(default_factory=list)
    """Configurations to evaluate; empty means all registered."""
    episodes: int = 50
    """Seeded episodes per configuration."""
    k: float = 0.0
    """Noise calibration factor (0 = the clean expert)."""
    seed: int = 0
