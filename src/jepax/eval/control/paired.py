"""Paired qualitative rollouts of two control runs (paper Figures 10-11 style).

For scenarios on which run a succeeded and run b failed, both controllers are re-run from the
same restored state (planners are seeded per scenario, so a re-run reproduces the recorded
outcome on the same machine; a mismatch is reported), and one PNG per family shows a's frames
above b's with the shared goal image at the end of both rows. Each suite family re-runs its
own scenarios (`jepax.pipelines.Pipeline.replay`, handed in by `jepax stats`: the tabletop suite
per family, single-task envs whose "family" is the env).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from jepax.data.corpus import open_corpus
from jepax.envs.scenarios import Scenario
from jepax.eval.control.mpc import make_planner

_FIELDS = ("id", "episode", "config", "family", "start_row", "goal_row", "budget_rows")


Replay = Callable[..., tuple[dict, np.ndarray]]
"""(result, scenario, corpus, manifest, planner, history, receding) -> (outcome record with
frames, goal frame (S, S, 3)): `jepax.pipelines.Pipeline.replay` bound to the result's suite."""


def _rerun(result: dict, sc: Scenario, image_size: int, corpus: Path, manifest: dict, replay):
    p = result["protocol"]
    planner, history, receding, _ = make_planner(
        p["planner_settings"],
        p.get("run"),
        "cpu",
        p["history"],
        image_size,
        manifest.get("camera", "front"),
        p.get("workers", 1),
    )
    return replay(result, sc, corpus, manifest, planner, history, receding)


def _strip(frames: list[np.ndarray], n: int) -> list[np.ndarray]:
    idx = np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int)
    return [frames[i] for i in idx]


def paired_rollouts(
    a: dict,
    b: dict,
    out: Path,
    replay: Replay,
    labels=("a", "b"),
    per_family: int = 1,
    n_frames: int = 6,
) -> dict:
    """Re-run and draw up to `per_family` scenarios per family where a succeeded and b failed;
    `replay` re-runs one scenario in the suite's env (`Replay`).

    Returns:
        {"figures": {family: png path}, "scenarios": [{id, family, a_success, b_success,
        reproduced}]}.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    corpus = Path(a["protocol"]["data"])
    m = open_corpus(corpus)
    sb = {s["id"]: s for s in b["scenarios"]}
    picked: dict[str, list[dict]] = {}
    for s in a["scenarios"]:
        if s["success"] and not sb[s["id"]]["success"]:
            if len(picked.setdefault(s["family"], [])) < per_family:
                picked[s["family"]].append(s)
    out.mkdir(parents=True, exist_ok=True)
    figures, rows = {}, []
    for fam, scs in picked.items():
        fig, axes = plt.subplots(
            2 * len(scs), n_frames + 1, figsize=(1.3 * (n_frames + 1), 2.7 * len(scs))
        )
        axes = np.atleast_2d(axes)
        for k, s in enumerate(scs):
            sc = Scenario(**{f: s[f] for f in _FIELDS})
            for j, (res, label) in enumerate(zip((a, b), labels, strict=True)):
                rec, goal = _rerun(res, sc, m["image_size"], corpus, m, replay)
                expected = res is a
                rows.append(
                    {
                        "id": sc.id,
                        "family": fam,
                        "run": label,
                        "success": rec["success"],
                        "reproduced": rec["success"] == expected,
                    }
                )
                for c, frame in enumerate(_strip(rec["frames"], n_frames)):
                    ax = axes[2 * k + j, c]
                    ax.imshow(frame)
                    ax.set_xticks([])
                    ax.set_yticks([])
                    if c == 0:
                        ax.set_ylabel(
                            f"{label}\n{'success' if rec['success'] else 'failure'}", fontsize=7
                        )
                axes[2 * k + j, -1].imshow(goal)
                axes[2 * k + j, -1].set_title("goal" if j == 0 else "", fontsize=7)
                for ax in axes[2 * k + j]:
                    ax.set_xticks([])
                    ax.set_yticks([])
        fig.suptitle(
            f"{fam}: {labels[0]} above, {labels[1]} below (same scenario, same planner)", fontsize=8
        )
        fig.tight_layout()
        path = out / f"paired_{fam}.png"
        fig.savefig(path, dpi=130)
        plt.close(fig)
        figures[fam] = str(path)
    return {"figures": figures, "scenarios": rows}
