"""`jepax report` asks each run's family (its pipeline) for the section its runs fill; a family
without one is refused in one line, and `probe.protocol=auto` is the family's protocol too."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest
from omegaconf import OmegaConf

import jepax.pipelines
from jepax.cli import main
from jepax.envs.suites import known_suites, suite_named
from jepax.errors import UsageError
from jepax.eval.probes.dispatch import auto_protocol
from jepax.eval.report.build import build_report
from jepax.pipelines import family_of, probe_protocol_of


def _run(root, suite: str, arm: str = "visual", seed: int = 0) -> str:
    """A run directory of `suite` with its config.yaml only (no eval results)."""
    corpus = root / f"corpus-{suite}"
    corpus.mkdir(parents=True, exist_ok=True)
    (corpus / "manifest.json").write_text(json.dumps({"suite": suite}))
    d = root / f"{suite}-{arm}-{seed}"
    d.mkdir(parents=True)
    cfg = {"arm": arm, "seed": seed, "preset": "tiny", "data": str(corpus)}
    OmegaConf.save(OmegaConf.create(cfg), d / "config.yaml")
    return str(d)


def _without_section(name: str):
    """`family_of`, with the family of suite `name` replaced by one that has no section."""

    def of(suite: str):
        return SimpleNamespace(name="sectionless") if suite == name else family_of(suite)

    return of


def test_a_run_whose_family_has_no_report_section_is_refused(tmp_path):
    runs = [_run(tmp_path, "tabletop"), _run(tmp_path, "tworoom", "jepax")]
    out = tmp_path / "report"
    with pytest.raises(UsageError) as e:
        build_report(runs, [], out, n_mc=99, family_of=_without_section("tworoom"))
    msg = str(e.value)
    assert "\n" not in msg
    assert msg == (
        f"jepax report: run {runs[1]} (suite 'tworoom'): its family 'sectionless' has no "
        "report section"
    )
    assert not out.exists()  # refused before anything is written


def test_the_cli_refuses_it_in_one_line(tmp_path, monkeypatch):
    run = _run(tmp_path, "cube")
    monkeypatch.setattr(jepax.pipelines, "family_of", _without_section("cube"))
    with pytest.raises(SystemExit) as e:
        main(["report", f"runs=[{run}]", f"out={tmp_path / 'r'}"])
    msg = str(e.value)
    assert "\n" not in msg.strip() and f"run {run} (suite 'cube')" in msg
    assert "has no report section" in msg


class _Custom:
    """A section of another family: the report must call it, not branch on its name."""

    name, key, per_environment = "custom", "custom", True

    def __call__(self, runs, inputs, show):
        return ["## Custom section", ""], {"runs": [r["dir"] for r in runs], "show": show}


def test_the_report_asks_the_family_for_its_section(tmp_path):
    runs = [_run(tmp_path, "reacher"), _run(tmp_path, "reacher", "jepax")]
    custom = SimpleNamespace(name="custom_family", report_section=_Custom())

    def of(suite: str):
        return custom if suite == "reacher" else family_of(suite)

    build_report(runs, [], tmp_path / "r", n_mc=99, family_of=of)
    md = (tmp_path / "r" / "report.md").read_text()
    numbers = json.loads((tmp_path / "r" / "report.json").read_text())
    assert numbers["custom"] == {"runs": runs, "show": True}
    assert "## Custom section" in md and "Table 1 layout" not in md
    assert "Table 5 layout" not in md  # the default suite's tables: only with its runs
    assert "environments Reacher x2" in md  # a per-environment section: the runs line counts
    assert "lewm" not in numbers


@pytest.mark.parametrize("name", known_suites())
def test_each_family_carries_its_section_and_probe_protocol(name):
    """A suite's family (its pipeline) is the one object that names its report section and
    probe protocol: the tabletop's multi-task ones, every single-task env's single-task ones."""
    suite, family = suite_named(name), family_of(name)
    assert family is jepax.pipelines.pipeline_of(suite)
    kind = "multitask" if suite.pipeline == "tabletop" else "singletask"
    assert family.report_section.name == kind
    assert family.probe_protocol == kind == probe_protocol_of(name)


def test_auto_protocol_is_the_one_it_is_handed(tmp_path):
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    (corpus / "manifest.json").write_text(json.dumps({"suite": "pusht"}))
    z = tmp_path / "z.npz"
    z.with_suffix(".json").write_text(json.dumps({"data": str(corpus)}))
    assert auto_protocol(z, lambda suite: f"asked {suite}") == "asked pusht"
    assert auto_protocol(z, probe_protocol_of) == "singletask"
    assert auto_protocol(tmp_path / "none.npz", lambda suite: "x") == "multitask"
