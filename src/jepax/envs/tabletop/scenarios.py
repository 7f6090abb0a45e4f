"""Held-out control scenarios of the tabletop suite (paper Appendix A, "Scenario sampling").

A scenario is one subtask segment of a test-split episode: the simulator is restored to the
segment's first row, the goal image is the frame of the row where the segment ends, and success
is the family's predicate on the trajectory the controller executes from there. Segments come
from episodes in which the expert completed that subtask, so every goal is reachable.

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
) -> list[Scenario]:
    """Draw up to `per_family` scenarios per family from `split` episodes of a corpus.

    `families` (default: every evaluated family the corpus has) may also name non-evaluated
    labels such as "righting" explicitly.
    """
    corpus = Path(corpus)
    m = open_corpus(corpus)
    pairs: dict[tuple[str, str], list[tuple[int, int, int]]] = {}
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
                pairs.setdefault((e["config"], fam), []).append((i, start, goal))
    rng = np.random.default_rng(seed)
    for key in sorted(pairs):  # a seeded order inside each configuration-subtask pair
        order = rng.permutation(len(pairs[key]))
        pairs[key] = [pairs[key][j] for j in order]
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
