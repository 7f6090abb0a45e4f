"""Held-out control scenarios of the tabletop suite (paper Appendix A, "Scenario sampling").

Two protocols (``scenarios.protocol``), both over segments of test-split episodes in which the
expert completed the subtask, so every goal is reachable:

- ``subtask`` (the paper's Tables 4-5 layout, default): a scenario is one whole subtask segment;
  the simulator is restored to its first row, the goal image is the frame of the row where it
  ends, and success is the family's predicate on the executed trajectory. The paper does not say
  which goal frame it uses; this is jepax's reading.
- ``goal_offset`` (LeWM's protocol): the start is a seeded random row inside the segment, the
  goal the row ``goal_offset`` chunks later (default 5 = one planning horizon, LeWM's 25 env
  steps), the budget twice the offset; success is the manipulated object at its goal-row pose
  (`jepax.envs.tabletop.goal_offset`). Several starts may come from one segment: within each
  configuration-family pair every segment gives one start before any gives a second.

Only the six evaluated families (`EVALUATED_FAMILIES`) are drawn unless `families` names others
explicitly: the righting/toppling group is in the corpus as training data, not as a control
family. Each family's quota is filled round-robin across the configurations that contain the family
(stratified by configuration-subtask pair), drawing segments within each pair in a seeded
random order. The draw depends only on the corpus and the seed, so every method is evaluated on
the same scenarios; each records its source episode for the clustered statistics.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from jepax.data.corpus import open_corpus
from jepax.envs.scenarios import Scenario
from jepax.envs.tabletop.tasks.base import EVALUATED_FAMILIES

BUDGET_FACTOR = 2.0
"""A scenario's budget is this many times the expert's segment length (LeWM: 50 steps for a
25-step goal offset)."""
PROTOCOLS = ("subtask", "goal_offset")


def segments(subtask: np.ndarray) -> list[tuple[int, int, int]]:
    """Contiguous runs of one label in a row sequence: (label, start, end) with end exclusive."""
    out = []
    start = 0
    for r in range(1, len(subtask) + 1):
        if r == len(subtask) or subtask[r] != subtask[start]:
            out.append((int(subtask[start]), start, r))
            start = r
    return out


def sample_scenarios(
    corpus: str | Path,
    per_family: int = 50,
    seed: int = 0,
    split: str = "test",
    families: list[str] | None = None,
    protocol: str = "subtask",
    goal_offset: int = 5,
) -> list[Scenario]:
    """Draw up to `per_family` scenarios per family from `split` episodes of a corpus.

    `families` (default: every evaluated family the corpus has) may also name non-evaluated
    labels such as "righting" explicitly. `protocol` and `goal_offset`: see the module docstring.

    Raises:
        ValueError: an unknown protocol, or a goal offset < 1 or longer than every segment.
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f"scenarios.protocol must be one of {PROTOCOLS}, got {protocol!r}")
    if protocol == "goal_offset" and goal_offset < 1:
        raise ValueError(f"scenarios.goal_offset must be >= 1 chunk, got {goal_offset}")
    corpus = Path(corpus)
    m = open_corpus(corpus)
    segs = _completed_segments(corpus, m, split)
    if protocol == "subtask":
        pairs = {
            key: [[(ep, start, goal)] for ep, start, goal, _ in items]
            for key, items in segs.items()
        }
    else:
        pairs = _offset_starts(corpus, m, segs, goal_offset, seed)
    rng = np.random.default_rng(seed)
    for key in sorted(pairs):  # a seeded order inside each configuration-subtask pair
        order = rng.permutation(len(pairs[key]))
        pairs[key] = _interleave([pairs[key][j] for j in order])
    # By default only the evaluated families: righting/toppling segments are training data.
    wanted = families or sorted({f for _, f in pairs if f in EVALUATED_FAMILIES})
    out: list[Scenario] = []
    for fam in wanted:
        keys = sorted(k for k in pairs if k[1] == fam)
        cursor = {k: 0 for k in keys}
        n = 0
        while n < per_family and any(cursor[k] < len(pairs[k]) for k in keys):
            for k in keys:  # round-robin across the configurations containing the family
                if n >= per_family or cursor[k] >= len(pairs[k]):
                    continue
                ep, start, goal = pairs[k][cursor[k]]
                cursor[k] += 1
                budget = int(np.ceil(BUDGET_FACTOR * (goal - start)))
                out.append(Scenario(len(out), ep, k[0], fam, start, goal, budget))
                n += 1
    return out


def _completed_segments(corpus: Path, m: dict, split: str) -> dict:
    """(configuration, family) -> [(episode, start, goal, shard file)] of the subtask segments
    the expert completed in `split` episodes (goal: the row where the segment ends)."""
    pairs: dict[tuple[str, str], list] = {}
    by_shard: dict[int, list[int]] = {}
    for i in m["splits"][split]:
        by_shard.setdefault(m["episodes"][i]["shard"], []).append(i)
    for si, eps in sorted(by_shard.items()):
        with h5py.File(corpus / m["shards"][si]["file"], "r") as h:
            fams = json.loads(h.attrs["families"])
            subtask = h["subtask"][:]
            sub_ok = h["subtask_success"][:]
        for i in eps:
            e = m["episodes"][i]
            rows = subtask[e["offset"] : e["offset"] + e["length"]]
            # The recorded outcome is that of each label's last segment (an earlier one ended
            # in a failure the expert recovered from, e.g. a dropped object).
            last = {label: (label, start, end) for label, start, end in segments(rows)}
            for label, start, end in last.values():
                fam = fams[label]
                if sub_ok[e["index"], label] != 1:
                    continue  # the expert failed this subtask: its end frame is no goal
                goal = min(end, e["length"] - 1)
                if goal - start < 1:
                    continue
                pairs.setdefault((e["config"], fam), []).append((i, start, goal, si))
    return pairs


def _offset_starts(corpus: Path, m: dict, segs: dict, offset: int, seed: int) -> dict:
    """(configuration, family) -> per segment, its drawable (episode, start, start + offset)
    in a seeded order; starts whose object already satisfies the goal are left out."""
    from jepax.envs.tabletop.goal_offset import already_reached
    from jepax.envs.tabletop.tasks import get_config

    longest = max(
        (goal - start for items in segs.values() for _, start, goal, _ in items), default=0
    )
    if offset > longest:
        raise ValueError(
            f"scenarios.goal_offset={offset} chunks is longer than every segment of the corpus "
            f"(the longest is {longest} chunks)"
        )
    rng = np.random.default_rng([seed, offset])
    out: dict[tuple[str, str], list] = {}
    poses: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for key, items in sorted(segs.items()):
        asset = get_config(key[0]).assets[0]
        for ep, start, goal, si in items:
            if goal - start < offset:
                continue
            if si not in poses:
                with h5py.File(corpus / m["shards"][si]["file"], "r") as h:
                    poses[si] = (h["obj_pos"][:, 0], h["obj_rot"][:, 0].reshape(-1, 3, 3))
            pos, rot = poses[si]
            o = m["episodes"][ep]["offset"]
            starts = [
                s
                for s in range(start, goal - offset + 1)
                if not already_reached(
                    pos[o + s], rot[o + s], pos[o + s + offset], rot[o + s + offset], asset, key[1]
                )
            ]
            if starts:
                out.setdefault(key, []).append(
                    [(ep, int(s), int(s) + offset) for s in rng.permutation(starts)]
                )
    return out


def _interleave(groups: list[list[tuple]]) -> list[tuple]:
    """The first item of every group, then the second of every group, ... (so the quota
    spreads over segments, hence episodes, before it takes a second start from one)."""
    out = []
    for rank in range(max((len(g) for g in groups), default=0)):
        out += [g[rank] for g in groups if rank < len(g)]
    return out
