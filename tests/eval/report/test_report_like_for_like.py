"""`jepax report` compares arms only like for like: runs that differ in more than arm and seed
(budget, batch, model, corpus, probe protocol) are refused with one line naming the
difference, or reported with the differences stated (``allow_mixed=true``)."""

from __future__ import annotations

import json

import pytest
from omegaconf import OmegaConf

from jepax.cli import main
from jepax.errors import UsageError
from jepax.eval.report.build import build_report
from jepax.identity import comparison_identity, identity_differences
from jepax.pipelines import family_of

PROBE = {"kind": "forecast", "head": "residual", "steps": 1500, "horizon": 10, "threads": 2}


def _write(path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def _run(root, arm, seed, budget=100, batch=32, fingerprint="c0ffee", probe=PROBE, lr=1e-3):
    """A finished-looking Two-Room run: resolved config, meta, forecast and decode records."""
    d = root / f"{arm}-{seed}-{budget}-{batch}-{fingerprint}"
    corpus = root / "corpus"
    _write(corpus / "manifest.json", {"suite": "tworoom"})
    cfg = {
        "arm": arm,
        "seed": seed,
        "preset": "tiny",
        "data": str(corpus),
        "out": str(d),  # differs between runs, never a difference
        "model": {"embed_dim": 64, "vision": {"patch_size": 8}},
        "train": {"batch_size": batch, "steps": budget, "num_workers": 0, "optim": {"lr": lr}},
    }
    d.mkdir(parents=True)
    OmegaConf.save(OmegaConf.create(cfg), d / "config.yaml")
    OmegaConf.save(OmegaConf.create(cfg), d / "resolved.yaml")
    meta = {
        "corpus_fingerprint": fingerprint,
        "training": {"steps": budget, "budget_steps": budget, "finished": False},
    }
    _write(d / "meta.json", meta)
    probe = {**probe, "latents": str(d / "eval" / "latents.npz")}  # a path: never compared
    _write(
        d / "eval" / "forecast.json",
        {
            "drift_mean": 0.5,
            "raw_mean": 1.0,
            "copy_mean": 1.5,
            "drift_per_h": [0.5],
            "protocol": probe,
        },
    )
    _write(
        d / "eval" / "decode.json", {"r2": {"effector_pos": 0.9}, "protocol": {"kind": "decode"}}
    )
    return str(d)


def test_identity_keeps_what_changes_the_numbers_and_drops_paths_and_hardware():
    cfg = {
        "model": {"embed_dim": 64},
        "train": {"batch_size": 32, "epochs": 3, "steps": 10, "num_workers": 4, "devices": 8},
        "out": "/somewhere",
    }
    meta = {"corpus_fingerprint": "abc", "training": {"budget_steps": 10}}
    ident = comparison_identity(cfg, meta, {"forecast": {"protocol": PROBE}, "control": None})
    assert ident == {
        "corpus": "abc",
        "budget (optimizer steps)": 10,
        "model.embed_dim": 64,
        "train.batch_size": 32,
        "forecast protocol.head": "residual",
        "forecast protocol.steps": 1500,
        "forecast protocol.horizon": 10,
    }
    # only keys every run records count: an older run without a field is not a mismatch
    a, b = dict(ident), {k: v for k, v in ident.items() if k != "model.embed_dim"}
    assert identity_differences({"a": a, "b": b}) == {}
    b["train.batch_size"] = 64
    assert identity_differences({"a": a, "b": b}) == {"train.batch_size": {"a": 32, "b": 64}}


@pytest.mark.parametrize(
    "visual, needle",
    [
        (
            {"budget": 300},
            "budget (optimizer steps) (Two-Room: Visual seed 0: 300; JEPA-x seed 0: 100)",
        ),
        ({"batch": 64}, "train.batch_size"),
        ({"fingerprint": "beef"}, "corpus"),
        ({"lr": 5e-4}, "train.optim.lr"),
        ({"probe": {**PROBE, "steps": 3000}}, "forecast protocol.steps"),
    ],
)
def test_runs_that_differ_are_refused_before_anything_is_written(tmp_path, visual, needle):
    runs = [_run(tmp_path, "visual", 0, **visual), _run(tmp_path, "jepax", 0)]
    out = tmp_path / "report"
    with pytest.raises(UsageError, match="differ in more than arm and seed") as e:
        build_report(runs, [], out, n_mc=99, family_of=family_of)
    assert needle in str(e.value) and "allow_mixed=true" in str(e.value)
    assert not out.exists()
    with pytest.raises(SystemExit, match="allow_mixed=true") as e:  # the CLI: one line
        main(["report", f"runs=[{','.join(runs)}]", f"out={out}"])
    assert "\n" not in str(e.value.code) and not out.exists()


def test_allow_mixed_reports_them_with_every_difference_stated(tmp_path):
    runs = [_run(tmp_path, "visual", 0, budget=300, batch=64), _run(tmp_path, "jepax", 0)]
    out = tmp_path / "report"
    main(["report", f"runs=[{','.join(runs)}]", f"out={out}", "allow_mixed=true"])
    md = (out / "report.md").read_text()
    assert "**Not a like-for-like comparison**" in md
    assert "`budget (optimizer steps)`: Visual seed 0: 300; JEPA-x seed 0: 100" in md
    assert "`train.batch_size`: Visual seed 0: 64; JEPA-x seed 0: 32" in md
    mixed = json.loads((out / "report.json").read_text())["protocol"]["mixed"]["tworoom"]
    assert set(mixed) == {"budget (optimizer steps)", "train.batch_size"}


def test_seeds_and_a_budget_sweep_are_like_for_like(tmp_path):
    """Seeds differ by design; a budget sweep's smaller budgets differ only in the budget; the
    tables compare each arm at its largest (the same for both arms)."""
    runs = [
        _run(tmp_path, arm, seed, budget=n)
        for arm in ("visual", "jepax")
        for seed in (0, 1)
        for n in (50, 100)
    ]
    build_report(runs, [], tmp_path / "report", n_mc=99, family_of=family_of)
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert report["protocol"]["mixed"] == {}
    # a budget sweep whose runs also differ in batch is refused
    odd = _run(tmp_path, "visual", 2, budget=50, batch=64)
    with pytest.raises(UsageError, match="train.batch_size"):
        build_report([*runs, odd], [], tmp_path / "report2", n_mc=99, family_of=family_of)


def _control(planner: str, n: int = 4) -> dict:
    scenarios = [
        {
            "id": i,
            "episode": i,
            "config": "lewm-tworoom",
            "family": "tworoom",
            "start_row": i,
            "goal_row": i + 5,
            "budget_rows": 10,
            "success": bool(i % 2),
            "rows": 10,
            "plans": 2,
        }
        for i in range(n)
    ]
    return {
        "success": {"overall": 0.5, "tworoom": 0.5},
        "success_pooled": 0.5,
        "solved_at_start": 0.0,
        "n_scenarios": n,
        "scenarios": scenarios,
        "protocol": {
            "planner": planner,
            "suite": "tworoom",
            "scenarios": {"n": n, "seed": 0, "split": "test", "goal_offset": 25},
            "data": "/a/path",  # never compared
        },
    }


def test_reference_rows_must_draw_the_runs_scenarios(tmp_path):
    runs = [_run(tmp_path, arm, 0) for arm in ("visual", "jepax")]
    for r in runs:
        _write(tmp_path / r / "eval" / "control.json", _control("cem"))
    same, other = tmp_path / "refs" / "random", tmp_path / "refs" / "expert"
    _write(same / "control.json", _control("random"))
    _write(
        other / "control.json",
        {
            **_control("expert"),
            "protocol": {
                **_control("expert")["protocol"],
                "scenarios": {"n": 4, "seed": 1, "split": "test", "goal_offset": 25},
            },
        },
    )
    # the same draw: fine
    build_report(runs, [str(same)], tmp_path / "ok", n_mc=99, family_of=family_of)
    with pytest.raises(
        UsageError, match=r"control protocol.scenarios.seed .*expert \(reference\): 1"
    ):
        build_report(runs, [str(same), str(other)], tmp_path / "bad", n_mc=99, family_of=family_of)


def test_an_unfinished_last_budget_compares_at_the_largest_common_one(tmp_path):
    """Visual has 50 and 100 steps, JEPA-x only 50 so far: the tables compare both at 50."""
    runs = [_run(tmp_path, "visual", 0, budget=n) for n in (50, 100)] + [
        _run(tmp_path, "jepax", 0, budget=50)
    ]
    build_report(runs, [], tmp_path / "report", n_mc=99, family_of=family_of)
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert report["protocol"]["mixed"] == {}
    compared = {r["dir"] for r in report["protocol"]["runs"]}
    assert compared == {runs[0], runs[2]}  # visual at 50, jepax at 50
