"""`jepax sweep` end to end on a smoke Two-Room corpus: arms x seeds x budgets, resume, report."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from jepax.cli import main


@pytest.fixture(scope="module")
def tworoom(tmp_path_factory):
    from jepax.envs.lewm.swm import swm_available

    ok, why = swm_available()
    if not ok:
        pytest.skip(why)
    out = tmp_path_factory.mktemp("tw") / "corpus"
    main(["collect", "suite=tworoom", "preset=smoke", f"out={out}"])
    return out


def _sweep_argv(data, out) -> list[str]:
    """Visual and JEPA-x, seeds 0 and 1, budgets 2 and 4 steps, smoke preset."""
    return [
        "sweep",
        f"data={data}",
        "arms=[visual,jepax]",
        "seeds=[0,1]",
        "steps=[2,4]",
        "preset=smoke",
        f"out={out}",
    ]


@pytest.fixture(scope="module")
def sweep(tworoom, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    main(_sweep_argv(tworoom, out))
    return out


def test_every_arm_seed_and_budget_is_trained_probed_and_evaluated(sweep):
    for arm in ("visual", "jepax"):
        for seed in (0, 1):
            for steps in (2, 4):
                run = sweep / "runs" / f"{arm}_seed{seed}_steps{steps}"
                meta = json.loads((run / "meta.json").read_text())
                assert meta["seed"] == seed and meta["arm"] == arm
                assert meta["training"]["steps"] == steps and meta["training"]["finished"]
                for f in ("forecast.json", "decode.json", "control.json"):
                    assert (run / "eval" / f).is_file(), (run, f)
    for ref in ("random", "expert"):
        assert (sweep / "refs" / ref / "control.json").is_file()
    plan = json.loads((sweep / "sweep.json").read_text())
    assert plan["arms"] == ["visual", "jepax"] and plan["seeds"] == [0, 1]
    assert plan["steps"] == [2, 4]


def test_each_snapshot_is_controlled_on_its_runs_scenarios_for_the_control_test(sweep, capsys):
    """``snapshot_control`` (default): the annealed half-budget model of every run is evaluated
    in closed loop on exactly its final model's scenarios, and the report's convergence record
    carries the control test computed from the two."""
    numbers = json.loads((sweep / "report" / "report.json").read_text())
    tested = {Path(t["dir"]).name: t["control"] for t in numbers["training"]}
    for arm in ("visual", "jepax"):
        run = sweep / "runs" / f"{arm}_seed0_steps4"
        snaps = sorted((run / "snapshots").glob("step-*"))
        assert snaps, run
        final = json.loads((run / "eval" / "control.json").read_text())
        snap = json.loads((run / "eval" / "snapshots" / snaps[0].name / "control.json").read_text())
        assert snap["protocol"]["run"] == str(snaps[0].resolve())
        key = ("id", "episode", "start_row", "goal_row")
        assert [[x[k] for k in key] for x in snap["scenarios"]] == [
            [x[k] for k in key] for x in final["scenarios"]
        ]
        test = tested[run.name]
        assert test["settled"] is not None and test["n"] == len(final["scenarios"])
        assert test["success_final"] == pytest.approx(final["success"]["overall"])
        assert test["success_snapshot"] == pytest.approx(snap["success"]["overall"])
        main(["show", f"run={run}"])
        assert f"control test {'passed' if test['settled'] else 'failed'}" in (
            capsys.readouterr().out
        )
    md = (sweep / "report" / "report.md").read_text()
    assert "Control test:" in md and "The control test over every seed" in md
    pooled = numbers["control_test_pooled"]["tworoom/visual/4"]  # both seeds of one budget
    assert pooled["seeds"] == [0, 1] and pooled["n"] == 2 * len(final["scenarios"])


def test_report_compares_the_largest_budget_and_shows_the_sweep(sweep):
    md = (sweep / "report" / "report.md").read_text()
    numbers = json.loads((sweep / "report" / "report.json").read_text())
    # Tables 1-2 pool each arm's two seeds at its largest budget (4 steps).
    drift = numbers["lewm"]["probe"]["tworoom"]["arms"]["visual"]["drift"]
    assert drift["seeds"] == [0, 1]
    expected = [
        json.loads(
            (sweep / "runs" / f"visual_seed{s}_steps4" / "eval" / "forecast.json").read_text()
        )["drift_mean"]
        for s in (0, 1)
    ]
    assert drift["values"] == pytest.approx(expected)
    assert set(numbers["budget"]["visual"]) == {"2", "4"}  # JSON keys
    assert len(numbers["budget"]["jepax"]["4"]["drift"]) == 2
    for steps in (2, 4):  # control against the budget: each seed's success on the same draw
        controls = [
            json.loads(
                (
                    sweep / "runs" / f"jepax_seed{s}_steps{steps}" / "eval" / "control.json"
                ).read_text()
            )
            for s in (0, 1)
        ]
        cell = numbers["budget"]["jepax"][str(steps)]
        assert cell["success"] == pytest.approx([c["success"]["overall"] for c in controls])
        assert cell["scenarios"] == [len(c["scenarios"]) for c in controls]
    assert "control success (pooled)" in md and "success at next budget" in md
    pooled = numbers["paired_pooled"]["tworoom"]["jepax"]
    assert pooled["seeds"] == [0, 1] and len(pooled["mcnemar_per_seed"]) == 2
    for title in (
        "Training budget sweep",
        "Paired tests over all training seeds",
        "Training: budget and convergence",
        "Decodability per axis",
    ):
        assert title in md
    for fig in ("budget.png", "loss_curves.png", "seeds_tworoom.png"):
        assert (sweep / "report" / "figures" / fig).is_file()
    assert len(numbers["training"]) == 8  # every run, every budget


def test_a_second_invocation_reuses_every_finished_stage(sweep, tworoom, capsys):
    run = sweep / "runs" / "jepax_seed1_steps4"
    before = (run / "deploy" / "weights.pt").stat().st_mtime_ns
    main(_sweep_argv(tworoom, sweep))
    out = capsys.readouterr().out
    assert "train jepax_seed1_steps4: reusing" in out and "jepax train arm=" not in out
    assert (run / "deploy" / "weights.pt").stat().st_mtime_ns == before


def test_a_sweep_directory_of_another_corpus_is_refused(sweep, tmp_path):
    other = tmp_path / "other"
    main(["collect", "suite=tworoom", "preset=smoke", f"out={other}", "seed=5"])
    with pytest.raises(SystemExit, match="sweep with data="):
        main(
            ["sweep", f"data={other}", "arms=[visual]", "seeds=[0]", "preset=smoke", f"out={sweep}"]
        )


def test_runs_side_by_side_train_the_same_models(sweep, tworoom, tmp_path, capfd):
    """`jobs=2`: two runs at a time, each in its own process at one torch thread; the same
    models as one after the other (up to thread-count rounding)."""
    import numpy as np

    out = tmp_path / "par"
    argv = ["sweep", f"data={tworoom}", "arms=[visual,jepax]", "seeds=[1]", "steps=[2]"]
    main([*argv, "preset=smoke", f"out={out}", "with_control=false", "jobs=2"])
    assert "2 jobs, 2 at a time, 1 torch thread(s) each" in capfd.readouterr().out
    for arm in ("visual", "jepax"):
        name = f"{arm}_seed1_steps2"
        rows = [
            [json.loads(ln) for ln in (d / "runs" / name / "metrics.jsonl").open()]
            for d in (sweep, out)
        ]
        assert [r["step"] for r in rows[0]] == [r["step"] for r in rows[1]]
        losses = [[r["loss"] for r in rs] for rs in rows]
        np.testing.assert_allclose(losses[1], losses[0], rtol=1e-4)
        drifts = [
            json.loads((d / "runs" / name / "eval" / "forecast.json").read_text())["drift_mean"]
            for d in (sweep, out)
        ]
        np.testing.assert_allclose(drifts[1], drifts[0], rtol=1e-3)


@pytest.mark.parametrize(
    ("arg", "match"),
    [
        ("arms=[visual,bogus]", "unknown arms"),
        ("seeds=[-1]", "seeds must be"),
        ("steps=[0]", "steps must be"),
        ("jobs=0", "jobs must be"),
    ],
)
def test_bad_plans_are_refused_before_anything_runs(tworoom, tmp_path, arg, match):
    with pytest.raises(SystemExit, match=match):
        main(["sweep", f"data={tworoom}", arg, "preset=smoke", f"out={tmp_path / 's'}"])
    assert not (tmp_path / "s" / "runs").exists()


def test_train_overrides_compose_and_are_part_of_the_plan(sweep, tworoom):
    with pytest.raises(SystemExit, match="train_overrides="):
        main(
            [
                "sweep",
                f"data={tworoom}",
                "arms=[visual]",
                "seeds=[0]",
                "preset=smoke",
                f"out={sweep}",
                "train_overrides=['train.optim.lr=0.5']",
            ]
        )


def test_a_sweep_trains_window_runs_with_its_annealed_snapshots(tworoom, tmp_path):
    """``train_overrides=['train.window_run=4']`` composes with the sweep's own snapshots
    ([0.4], cooldown 0.1): every run trains on runs of 4 windows, and its snapshot, annealed
    on runs of 4, is written and probed."""
    out = tmp_path / "runs4"
    main(
        [
            "sweep",
            f"data={tworoom}",
            "arms=[visual]",
            "seeds=[0]",
            "steps=[3]",
            "preset=smoke",
            f"out={out}",
            "with_control=false",
            "train_overrides=['train.window_run=4']",
        ]
    )
    from omegaconf import OmegaConf

    run = out / "runs" / "visual_seed0_steps3"
    cfg = OmegaConf.load(run / "config.yaml").train
    assert (cfg.window_run, list(cfg.snapshots), cfg.snapshot_cooldown) == (4, [0.4], 0.1)
    assert json.loads((run / "meta.json").read_text())["training"]["finished"]
    info = json.loads((run / "snapshots" / "step-000001" / "config.json").read_text())["jepax"]
    assert (info["cooldown_steps"], info["trained_steps"]) == (1, 2)
    assert (run / "eval" / "snapshots" / "step-000001" / "forecast.json").is_file()
    assert json.loads((out / "sweep.json").read_text())["train_overrides"] == ["train.window_run=4"]


def test_unsolved_too_adds_the_unsolved_only_draw_beside_the_first(sweep, tworoom, tmp_path):
    """``unsolved_too=true`` on a finished sweep: every run keeps its control.json and gains
    ``eval/control-unsolved/`` (only starts not at their goal), the references are redrawn the
    same way, and ``report-unsolved`` reports exactly those results under that protocol."""
    import shutil

    out = tmp_path / "s"
    shutil.copytree(sweep, out)  # copy2: the mtimes that mark finished stages are kept
    runs = [out / "runs" / f"{arm}_seed0_steps4" for arm in ("visual", "jepax")]
    before = [(r / "eval" / "control.json").stat().st_mtime_ns for r in runs]
    argv = ["sweep", f"data={tworoom}", "arms=[visual,jepax]", "seeds=[0]", "steps=[4]"]
    main([*argv, "preset=smoke", f"out={out}", "unsolved_too=true"])
    assert [(r / "eval" / "control.json").stat().st_mtime_ns for r in runs] == before
    numbers = json.loads((out / "report-unsolved" / "report.json").read_text())
    table2 = numbers["lewm"]["control"]["tworoom"]
    assert table2["solved_at_start"] == 0.0
    for run, arm in zip(runs, ("visual", "jepax"), strict=True):
        c = json.loads((run / "eval" / "control-unsolved" / "control.json").read_text())
        assert c["protocol"]["scenarios"]["unsolved_only"] is True and c["solved_at_start"] == 0
        assert table2["arms"][arm]["values"] == [c["success"]["overall"]]
    for ref in ("random", "expert"):
        c = json.loads((out / "refs-unsolved" / ref / "control.json").read_text())
        assert c["protocol"]["scenarios"]["unsolved_only"] is True
        assert table2["refs"][ref] == c["success"]["overall"]
    for run in runs:  # the snapshot's control test on the same draw
        for snap in (run / "eval" / "snapshots").glob("step-*"):
            assert (snap / "control-unsolved" / "control.json").is_file()
    assert "unsolved-only draw" in (out / "report-unsolved" / "report.md").read_text()
    assert "unsolved-only" not in (out / "report" / "report.md").read_text()


def test_unsolved_too_is_refused_without_control_or_on_the_tabletop(
    tworoom, smoke_corpus, tmp_path
):
    argv = ["sweep", "preset=smoke", f"out={tmp_path / 's'}", "unsolved_too=true"]
    with pytest.raises(SystemExit, match="unsolved_too=true needs with_control=true"):
        main([*argv, f"data={tworoom}", "with_control=false"])
    with pytest.raises(SystemExit, match="unsolved_too=true needs a single-task corpus"):
        main([*argv, f"data={smoke_corpus}"])
    assert not (tmp_path / "s" / "runs").exists()
