"""Directories of the wrong kind or plan, unfinished runs and the last tracebacks: each refused
in one line before anything is written, and nothing already written is lost."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from jepax import commands
from jepax.cli import main
from jepax.dirkind import MARKER, DirKindError, claim_dir, infer_kind, kind_of, read_marker
from jepax.errors import UsageError
from jepax.experiment import Experiment


def _exit_line(argv: list[str]) -> str:
    """The one line `jepax <argv>` exits with (it must fail)."""
    with pytest.raises(SystemExit) as e:
        main(argv)
    text = str(e.value.code)
    assert "\n" not in text and "Traceback" not in text, text
    return text


def _tree(path: Path) -> dict[str, int]:
    return {str(p.relative_to(path)): p.stat().st_size for p in sorted(path.rglob("*"))}


# ------------------------------------------------------------------------------ the marker


def test_claim_records_the_kind_and_refuses_another(tmp_path):
    d = claim_dir(tmp_path / "c", "corpus", "jepax collect", plan={"plan": "abc"})
    assert read_marker(d)["kind"] == "corpus" and read_marker(d)["plan"] == {"plan": "abc"}
    claim_dir(d, "corpus", "jepax collect", plan={"plan": "abc"})  # the same: accepted
    with pytest.raises(DirKindError, match="is a corpus directory .*not a run directory"):
        claim_dir(d, "run", "jepax train")
    with pytest.raises(DirKindError, match="another plan .*plan: 'abc' -> 'xyz'"):
        claim_dir(d, "corpus", "jepax collect", plan={"plan": "xyz"})
    (tmp_path / "f").write_text("x")
    with pytest.raises(DirKindError, match="is a file, not a directory"):
        claim_dir(tmp_path / "f", "run", "jepax train")


def test_directories_without_a_marker_are_recognised_by_their_files(tmp_path):
    for kind, name in [
        ("corpus", "manifest.json"),
        ("run", "meta.json"),
        ("export", "weights.pt"),
        ("experiment", "runs"),
        ("eval", "control.json"),
        ("report", "report.md"),
    ]:
        d = tmp_path / kind
        d.mkdir()
        (d / name).mkdir() if name == "runs" else (d / name).write_text("{}")
        assert infer_kind(d) == kind == kind_of(d)
    assert infer_kind(tmp_path / "nothing") is None


def test_fresh_empties_only_its_own_kind(tmp_path):
    run = tmp_path / "run"
    claim_dir(run, "run", "jepax train")
    (run / "meta.json").write_text("{}")
    before = _tree(run)
    with pytest.raises(DirKindError, match="is a run directory"):
        claim_dir(run, "experiment", "jepax demo", fresh=True)
    assert _tree(run) == before
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "mine.txt").write_text("keep me")
    with pytest.raises(DirKindError, match="fresh=true would delete .*mine.txt"):
        claim_dir(notes, "experiment", "jepax demo", fresh=True)
    assert (notes / "mine.txt").read_text() == "keep me"
    exp = claim_dir(tmp_path / "exp", "experiment", "jepax demo")
    (exp / "runs").mkdir()
    (exp / ".jepax-experiment.lock").write_text("{}")
    claim_dir(exp, "experiment", "jepax demo", fresh=True)
    assert sorted(p.name for p in exp.iterdir()) == sorted([".jepax-experiment.lock", MARKER])


def test_an_experiment_refuses_a_run_a_stranger_and_another_plan(tmp_path, smoke_run):
    run = tmp_path / "run"
    shutil.copytree(smoke_run, run)
    before = _tree(run)
    with pytest.raises(DirKindError, match="is a run directory"):
        with Experiment.start(run, fresh=True):
            pass
    assert _tree(run) == before  # nothing deleted, no lock left behind
    notes = tmp_path / "home"
    notes.mkdir()
    (notes / "thesis.tex").write_text("x")
    with pytest.raises(DirKindError, match="fresh=true would delete"):
        with Experiment.start(notes, fresh=True):
            pass
    assert sorted(p.name for p in notes.iterdir()) == ["thesis.tex"]
    exp = tmp_path / "exp"
    with Experiment.start(exp, False, plan={"command": "demo", "suite": "tworoom"}):
        pass
    with pytest.raises(DirKindError, match="another plan .*suite: 'tworoom' -> 'pusht'"):
        with Experiment.start(exp, False, plan={"command": "demo", "suite": "pusht"}):
            pass
    with pytest.raises(DirKindError, match="command: 'demo' -> 'sweep'"):
        with Experiment.start(exp, False, label="sweep", plan={"command": "sweep"}):
            pass


# ------------------------------------------------------------------ commands into directories


def test_collect_into_a_run_and_train_into_a_corpus_are_refused(tmp_path, smoke_corpus, smoke_run):
    run = tmp_path / "run"
    shutil.copytree(smoke_run, run)
    before = _tree(run)
    line = _exit_line(["collect", "preset=smoke", f"out={run}"])
    assert "is a run directory" in line and "not a corpus directory" in line
    assert _tree(run) == before
    corpus_before = _tree(smoke_corpus)
    line = _exit_line(["train", "arm=visual", f"data={smoke_corpus}", "preset=smoke",
                       f"out={smoke_corpus}", "train.epochs=1"])  # fmt: skip
    assert "is a corpus directory" in line and "not a run directory" in line
    assert _tree(smoke_corpus) == corpus_before
    line = _exit_line(["export", f"run={smoke_run}", f"out={smoke_corpus}"])
    assert "is a corpus directory" in line and "not an export directory" in line
    assert _tree(smoke_corpus) == corpus_before


# ------------------------------------------------------------- reuse checks what it reuses


def test_a_finished_collect_stage_of_another_plan_is_not_reused(tmp_path, smoke_corpus):
    corpus = tmp_path / "exp" / "corpus"
    shutil.copytree(smoke_corpus, corpus)
    with Experiment.start(tmp_path / "exp", False) as s:
        s.run(
            "collect", corpus / "manifest.json", commands.collect, ["preset=smoke", f"out={corpus}"]
        )  # fmt: skip  (the same plan: reused)
        with pytest.raises(ValueError, match=r"another plan \(seed: 0 -> 1\)"):
            s.run("collect", corpus / "manifest.json", commands.collect,
                  ["preset=smoke", f"out={corpus}", "seed=1"])  # fmt: skip
        with pytest.raises(ValueError, match="another plan"):
            s.run("collect", corpus / "manifest.json", commands.collect,
                  ["suite=tworoom", "preset=smoke", f"out={corpus}"])  # fmt: skip


def _control_json(path: Path, **fields) -> None:
    path.mkdir(parents=True, exist_ok=True)
    (path / "control.json").write_text(json.dumps(fields))


def test_reference_rows_of_another_corpus_or_draw_are_not_reused(tmp_path, smoke_corpus):
    from jepax.data.corpus import read_manifest
    from jepax.identity import corpus_fingerprint

    here = corpus_fingerprint(read_manifest(smoke_corpus))
    refs = tmp_path / "exp" / "refs"
    with Experiment.start(tmp_path / "exp", False) as s:
        _control_json(refs / "random", corpus_fingerprint="0123456789abcdef",
                      protocol={"planner": "random"})  # fmt: skip
        with pytest.raises(UsageError, match="evaluated on corpus 0123456789abcdef.*not the same"):
            s.references(smoke_corpus, "smoke")
        _control_json(refs / "random", corpus_fingerprint=here,
                      protocol={"planner": "random", "scenarios": {"seed": 7}})  # fmt: skip
        with pytest.raises(UsageError, match=r"other scenarios \(scenarios.seed: 7 -> 0\)"):
            s.references(smoke_corpus, "smoke")
        _control_json(refs / "random", corpus_fingerprint=here,
                      protocol={"planner": "expert", "scenarios": {"seed": 0}})  # fmt: skip
        with pytest.raises(UsageError, match="planner 'expert', not 'random'"):
            s.references(smoke_corpus, "smoke")


def test_a_finished_run_of_another_seed_is_not_reused(tmp_path, smoke_corpus, smoke_run):
    exp = tmp_path / "exp"
    shutil.copytree(smoke_run, exp / "runs" / "visual")
    overrides = ["arm=visual", f"data={smoke_corpus}", "preset=smoke", "train.epochs=1"]
    with Experiment.start(exp, False) as s:
        run = exp / "runs" / "visual"
        s.run("train", run / "meta.json", commands.train, [*overrides, f"out={run}"])  # reused
        with pytest.raises(ValueError, match=r"another config \(seed: 0 -> 1\)"):
            s.run("train", run / "meta.json", commands.train, [*overrides, f"out={run}", "seed=1"])


# --------------------------------------------------------------------- unfinished runs


@pytest.fixture
def killed_run(tmp_path, smoke_run) -> Path:
    """The smoke run as a kill -9 during training leaves it: no ``training`` record."""
    run = tmp_path / "killed"
    shutil.copytree(smoke_run, run)
    meta = json.loads((run / "meta.json").read_text())
    meta.pop("training")
    (run / "meta.json").write_text(json.dumps(meta))
    return run


def test_a_run_without_a_training_record_is_unfinished_everywhere(
    tmp_path, killed_run, smoke_corpus
):
    for argv in (
        ["probe", "kind=latents", f"run={killed_run}", f"data={smoke_corpus}",
         f"out={tmp_path / 'l.npz'}"],
        ["control", f"run={killed_run}", f"data={smoke_corpus}", "preset=smoke",
         f"out={tmp_path / 'ctl'}"],
        ["export", f"run={killed_run}", f"out={tmp_path / 'exp'}"],
    ):  # fmt: skip
        line = _exit_line(argv)
        assert "no training record" in line and "allow_partial=true" in line, line
    assert not (tmp_path / "l.npz").exists() and not (tmp_path / "exp").exists()
    main(["export", f"run={killed_run}", f"out={tmp_path / 'exp'}", "allow_partial=true"])
    assert (tmp_path / "exp" / "weights.pt").is_file()


def test_show_calls_a_run_without_a_training_record_unfinished(killed_run, capsys):
    main(["show", f"run={killed_run}"])
    out = capsys.readouterr().out
    assert "unfinished" in out and "converged" not in out.lower().replace("convergence", "")


# ------------------------------------------------------------------ the last tracebacks


def test_weights_that_disagree_with_config_json_are_one_line(tmp_path, smoke_run, smoke_corpus):
    run = tmp_path / "bad"
    shutil.copytree(smoke_run, run)
    path = run / "deploy" / "config.json"
    cfg = json.loads(path.read_text())
    cfg["predictor"]["mlp_dim"] *= 2
    cfg["jepax"]["model"]["predictor"]["mlp_dim"] *= 2
    path.write_text(json.dumps(cfg))
    for argv in (
        [
            "probe",
            "kind=latents",
            f"run={run}",
            f"data={smoke_corpus}",
            f"out={tmp_path / 'l.npz'}",
        ],
        ["export", f"run={run}", f"out={tmp_path / 'e'}"],
    ):
        line = _exit_line(argv)
        assert "the weights and config.json disagree" in line, line


def test_out_paths_the_file_system_cannot_hold_are_one_line(tmp_path, smoke_corpus):
    base = ["train", "arm=visual", f"data={smoke_corpus}", "preset=smoke"]
    line = _exit_line([*base, f"out={tmp_path / ('a' * 300)}"])
    assert "300 bytes" in line and "255" in line
    deep = tmp_path.joinpath(*["d" * 200] * 25)
    line = _exit_line([*base, f"out={deep}"])
    assert "use a shorter out=" in line
    (tmp_path / "plain").write_text("x")
    line = _exit_line([*base, f"out={tmp_path / 'plain' / 'run'}"])
    assert "which is a file, not a directory" in line and "read-only" not in line


def test_a_non_ascii_unquoted_override_says_that_quoting_fixes_it(tmp_path):
    line = _exit_line(["show", "run=é"])
    assert "token recognition error" in line and """'run="é"'""" in line
