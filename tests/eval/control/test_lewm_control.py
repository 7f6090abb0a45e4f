"""`jepax control` on LeWM-environment corpora: LeWM's protocol, smoke-sized, every env."""

import json

import pytest

from jepax.envs.lewm.swm import swm_available

ok, why = swm_available()
pytestmark = pytest.mark.skipif(not ok, reason=why)
ENVS = ("pusht", "tworoom", "cube", "reacher")


@pytest.fixture(scope="module")
def setups(tmp_path_factory):
    """Per env: a smoke corpus and a smoke-trained visual model."""
    from jepax.cli import main

    root = tmp_path_factory.mktemp("lewm-control")
    for env in ENVS:
        main(
            [
                "collect",
                f"suite={env}",
                "preset=smoke",
                f"out={root / env / 'corpus'}",
                "episodes=9",
                "episode_steps=60",
            ]
        )
        main(
            [
                "train",
                "arm=visual",
                f"data={root / env / 'corpus'}",
                "preset=smoke",
                f"out={root / env / 'run'}",
                "train.progress=false",
            ]
        )
    return root


def _control(root, env, *args):
    from jepax.cli import main

    out = root / env / f"ctl-{'-'.join(a.split('=')[-1] for a in args)}"
    main(
        [
            "control",
            f"data={root / env / 'corpus'}",
            "preset=smoke",
            "scenarios.n=4",
            f"out={out}",
            *args,
        ]
    )
    return json.loads((out / "control.json").read_text())


@pytest.mark.parametrize("env", ENVS)
def test_cem_control_runs_with_lewm_protocol(setups, env):
    r = _control(setups, env, f"run={setups / env / 'run'}", "planner=cem")
    p = r["protocol"]
    assert p["suite"] == env and p["planner"] == "cem"
    assert p["scenarios"]["goal_offset"] == 25 and p["scenarios"]["budget"] == 50
    assert p["planner_settings"]["action_block"] == 5
    assert p["planner_settings"]["action_dim"] == (5 if env == "cube" else 2)
    assert r["n_scenarios"] == 4 and set(r["success"]) == {"overall", env}
    for s in r["scenarios"]:
        assert s["rows"] == 10 and s["plans"] == 2  # 50 env steps = 2 plans of 5 x 5
        assert s["goal_row"] - s["start_row"] == 5
        assert s["success"] or not s["solved_at_start"]  # a start within tolerance counts
    assert r["solved_at_start"] == sum(s["solved_at_start"] for s in r["scenarios"]) / 4


@pytest.mark.parametrize("env", ENVS)
def test_expert_replay_reaches_the_dataset_goal(setups, env):
    """Replaying the data's own actions from the restored start reaches the goal state, so the
    restore + goal + predicate chain is right (Push-T's restore advances physics by 10 ms)."""
    r = _control(setups, env, "planner=expert")
    assert r["success_pooled"] >= (0.75 if env == "pusht" else 1.0)


def test_same_scenarios_for_every_method_and_mcnemar(setups, tmp_path):
    from jepax.cli import main
    from jepax.stats import mcnemar_exact

    a = _control(setups, "tworoom", "planner=expert")
    b = _control(setups, "tworoom", "planner=random")
    key = lambda s: (s["id"], s["episode"], s["start_row"])  # noqa: E731
    assert [key(s) for s in a["scenarios"]] == [key(s) for s in b["scenarios"]]
    da = setups / "tworoom" / "ctl-expert"
    db = setups / "tworoom" / "ctl-random"
    main(["stats", f"a={da}", f"b={db}", f"out={tmp_path}"])
    st = json.loads((tmp_path / "stats.json").read_text())
    import numpy as np

    want = mcnemar_exact(
        np.array([s["success"] for s in a["scenarios"]]),
        np.array([s["success"] for s in b["scenarios"]]),
    )
    assert st["comparisons"]["all"]["mcnemar"]["p_value"] == pytest.approx(want.p_value)
    assert st["comparisons"]["tworoom"]["success_a"] == a["success_pooled"]


def test_stats_pools_lists_of_control_results_over_seeds(setups, tmp_path):
    """`jepax stats a=[..] b=[..]`: one pair per seed, the pooled clustered test over them (the
    report's pooled test, for any two sets of results), and mismatched lists refused."""
    from jepax.cli import main
    from jepax.stats import compare_control_pooled

    a = _control(setups, "tworoom", "planner=expert")
    b = _control(setups, "tworoom", "planner=random")
    da, db = (setups / "tworoom" / f"ctl-{p}" for p in ("expert", "random"))
    main(["stats", f"a=[{da},{da}]", f"b=[{db},{da}]", f"out={tmp_path}", "n_mc=2000"])
    st = json.loads((tmp_path / "stats.json").read_text())
    n = len(a["scenarios"])
    assert [p["comparisons"]["all"]["n"] for p in st["pairs"]] == [n, n]
    assert st["pairs"][1]["comparisons"]["all"]["sign_flip"]["mean_diff"] == 0.0
    want = compare_control_pooled([(a, b), (a, a)], n_mc=2000)
    assert st["pooled"]["n"] == 2 * n and st["pooled"]["seeds"] == 2
    assert st["pooled"]["mean_diff"] == pytest.approx(want["mean_diff"])
    assert st["pooled"]["sign_flip"]["p_value"] == pytest.approx(want["sign_flip"]["p_value"])
    with pytest.raises(SystemExit, match="a lists 2 control results and b 1"):
        main(["stats", f"a=[{da},{da}]", f"b=[{db}]", f"out={tmp_path / 'x'}"])
    with pytest.raises(SystemExit, match="rollouts= needs one"):
        main(["stats", f"a=[{da},{da}]", f"b=[{db},{db}]", "rollouts=1", f"out={tmp_path / 'y'}"])
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_goal_offset_must_be_a_multiple_of_the_frameskip(setups):
    with pytest.raises(SystemExit, match="multiples of the corpus's frameskip"):
        _control(setups, "tworoom", "planner=random", "scenarios.goal_offset=23")


def test_model_and_corpus_action_layouts_must_agree(setups):
    """A model trained on 10-wide Two-Room chunks cannot plan on Cube's 25-wide ones."""
    with pytest.raises(SystemExit, match="25"):
        _control(setups, "cube", f"run={setups / 'tworoom' / 'run'}", "planner=cem")


def test_paired_rollouts_rerun_and_reproduce(setups, tmp_path):
    """`jepax stats rollouts=1` re-runs a scenario a won and b lost, in the LeWM env."""
    from jepax.cli import main

    a = _control(setups, "cube", "planner=expert")
    b = _control(setups, "cube", "planner=random")
    pairs = zip(a["scenarios"], b["scenarios"], strict=True)
    if not any(x["success"] and not y["success"] for x, y in pairs):
        pytest.skip("no scenario where the expert won and random lost")
    main(
        [
            "stats",
            f"a={setups / 'cube' / 'ctl-expert'}",
            f"b={setups / 'cube' / 'ctl-random'}",
            f"out={tmp_path}",
            "rollouts=1",
            "labels=[expert,random]",
        ]
    )
    st = json.loads((tmp_path / "stats.json").read_text())
    runs = st["paired_rollouts"]["scenarios"]
    assert runs and all(r["reproduced"] for r in runs)
    assert (tmp_path / "paired_cube.png").exists()


def test_unsolved_only_draws_starts_that_do_not_meet_the_goal(setups):
    a = _control(setups, "cube", "planner=random", "scenarios.unsolved_only=true")
    assert a["solved_at_start"] == 0.0
    assert not any(s["solved_at_start"] for s in a["scenarios"])
    assert a["protocol"]["scenarios"]["unsolved_only"] is True
    b = _control(setups, "cube", "planner=expert", "scenarios.unsolved_only=true")
    key = lambda s: (s["episode"], s["start_row"])  # noqa: E731
    assert [key(s) for s in a["scenarios"]] == [key(s) for s in b["scenarios"]]


@pytest.mark.parametrize("rung", [["planner.dynamics=sim"], ["planner.cost=pixels"]])
def test_simulator_rungs_are_refused_on_a_lewm_corpus(setups, tmp_path, rung):
    from jepax.cli import main

    env = ENVS[0]
    with pytest.raises(SystemExit) as e:
        main(
            [
                "control",
                f"data={setups / env / 'corpus'}",
                "preset=smoke",
                "planner=cem",
                f"run={setups / env / 'run'}",
                f"out={tmp_path / 'x'}",
                *rung,
            ]
        )
    msg = str(e.value.code)
    assert "\n" not in msg.strip() and "tabletop" in msg, msg
    assert not (tmp_path / "x" / "control.json").exists()
