"""The suite seam: the registry, the protocol, and that the suite is decided in one place."""

import re
from pathlib import Path

import pytest

from jepax.envs.suites import (
    Suite,
    UnknownSuiteError,
    _missing,
    corpus_suite,
    known_suites,
    record_suite,
    suite_named,
    suite_of,
)
from jepax.pipelines import Pipeline, pipeline_of, pipelines

SRC = Path(__file__).resolve().parents[2] / "src" / "jepax"


def test_builtin_suites_come_first_in_the_paper_order():
    assert known_suites()[:5] == ("tabletop", "pusht", "tworoom", "cube", "reacher")


@pytest.mark.parametrize("name", known_suites())
def test_every_registered_suite_implements_the_protocol(name):
    s = suite_named(name)
    assert not _missing(s), _missing(s)
    assert s.name == name
    assert s.control_defaults.planner in ("cem", "zcem")
    assert s.pipeline in pipelines()
    if s.collect_defaults is not None:
        assert s.collect_defaults.policy in s.policies
        assert pipeline_of(s).config("collect") == (
            "collect_single_task",
            ("collect_single_task",),
        )
        # what the single-task collector reads, promised by the protocol
        assert isinstance(s.seed_key, int) and s.corpus_config and s.corpus_group
    else:
        assert s.seed_key is None and s.corpus_config is None and s.corpus_group is None


def test_single_task_seed_keys_and_corpus_labels_are_unchanged():
    """Episode seeds and corpus labels of every corpus collected so far."""
    names = ("tabletop", "pusht", "tworoom", "cube", "reacher", "pusher")
    got = {n: (suite_named(n).seed_key, suite_named(n).corpus_config) for n in names}
    assert got == {
        "tabletop": (None, None),
        "pusht": (0, "lewm-pusht"),
        "tworoom": (1, "lewm-tworoom"),
        "cube": (2, "lewm-cube"),
        "reacher": (3, "lewm-reacher"),
        "pusher": (303946181, "pusher"),  # zlib.crc32(b"pusher"), the default
    }
    assert {suite_named(n).corpus_group for n in ("pusht", "cube")} == {"lewm"}


def test_unknown_suite_is_one_line_naming_the_known_ones():
    with pytest.raises(UnknownSuiteError) as e:
        suite_named("atari")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("unknown suite 'atari'; suites: tabletop, pusht")
    assert all(n in msg for n in known_suites())


def test_manifest_and_records_are_read_by_the_registry(tmp_path):
    assert suite_of({}).name == "tabletop"  # corpora from before the key
    assert suite_of({"suite": "cube"}).name == "cube"
    assert corpus_suite(tmp_path / "missing").name == "tabletop"
    (tmp_path / "manifest.json").write_text('{"suite": "reacher"}')
    assert corpus_suite(tmp_path).name == "reacher"
    assert record_suite({"protocol": {"planner": "cem"}}).name == "tabletop"
    assert record_suite({"protocol": {"suite": "pusht"}}).name == "pusht"
    with pytest.raises(UnknownSuiteError, match="unknown suite 'x'"):
        suite_of({"suite": "x"})


def test_the_cli_picks_configs_from_the_suite(tmp_path):
    from jepax.cli import _variant

    assert _variant("collect", ["suite=tworoom"]) == (
        "collect_single_task",
        ("collect_single_task",),
    )
    assert _variant("collect", []) == ("collect", ("collect",))
    (tmp_path / "manifest.json").write_text('{"suite": "cube"}')
    assert _variant("control", [f"data={tmp_path}"])[0] == "control_single_task"
    assert _variant("control", [f"data={tmp_path / 'none'}"])[0] == "control"
    with pytest.raises(SystemExit, match="unknown suite 'atari'; suites: tabletop"):
        _variant("demo", ["suite=atari"])


MANIFEST_READS = [
    r"""\.get\(\s*["']suite["']\s*,""",  # manifest.get("suite", "tabletop") and the like
    r"""\.get\(\s*["']suite["']\s*\)\s*or""",  # protocol.get("suite") or "tabletop"
    r"""\b(manifest|m)\s*\[\s*["']suite["']\s*\]""",
    r"""[=!]=\s*["']tabletop["']|["']tabletop["']\s*[=!]=""",  # branching on the name
    r"""from jepax\.envs\.lewm import .*\b(SUITES|make_env|adapter_class)\b""",
]


def test_the_suite_is_decided_in_one_place():
    """Only jepax.envs.suites reads a manifest's or a control record's `suite` and maps it to
    a Suite; no other module branches on a suite's name."""
    hits = []
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC).as_posix()
        if rel == "envs/suites.py":
            continue
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if any(re.search(p, line) for p in MANIFEST_READS):
                hits.append(f"{rel}:{n}: {line.strip()}")
    assert not hits, "\n".join(hits)


def test_suite_protocol_is_runtime_checkable():
    assert isinstance(suite_named("tabletop"), Suite)


def test_every_pipeline_implements_its_protocol():
    assert set(pipelines()) == {"single_task", "tabletop"}
    for name, p in pipelines().items():
        assert isinstance(p, Pipeline) and p.name == name


def test_a_suite_naming_an_unknown_pipeline_is_one_line():
    from dataclasses import replace

    from jepax.errors import UsageError

    odd = replace(suite_named("tworoom"), name="odd")
    object.__setattr__(odd, "pipeline", "nope")  # a ClassVar on the frozen dataclass
    with pytest.raises(UsageError, match="suite 'odd' names pipeline 'nope'; pipelines: single"):
        pipeline_of(odd)
