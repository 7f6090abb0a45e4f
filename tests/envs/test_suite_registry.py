"""The suite registry is explicit and lazy: names without imports, a module imported when its
suite is asked for, and a module that fails to import breaks only its own suite."""

import json
import subprocess
import sys

import pytest

from jepax.envs import suites
from jepax.envs.suites import (
    REGISTRY,
    SuiteLoadError,
    UnknownSuiteError,
    known_suites,
    suite_named,
)

BUILTIN = ("tabletop", "pusht", "tworoom", "cube", "reacher", "pusher")


@pytest.fixture
def broken(monkeypatch, tmp_path):
    """A suite `broken` whose module raises on import, registered after the built-ins."""
    (tmp_path / "jepax_test_broken_env.py").write_text(
        "JEPAX_SUITES = ()\nraise RuntimeError('the simulator is\\nnot installed')\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(REGISTRY, "broken", "jepax_test_broken_env:JEPAX_SUITES")
    return "broken"


def test_known_suites_keep_the_builtin_order():
    assert known_suites()[: len(BUILTIN)] == BUILTIN
    with pytest.raises(UnknownSuiteError) as e:
        suite_named("x")
    assert str(e.value).startswith("unknown suite 'x'; suites: " + ", ".join(BUILTIN))


def test_a_broken_module_breaks_only_its_own_suite(broken):
    assert broken in known_suites()  # listed: listing imports nothing
    with pytest.raises(SuiteLoadError) as e:
        suite_named(broken)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg == (
        "suite 'broken' (jepax_test_broken_env:JEPAX_SUITES): module jepax_test_broken_env "
        "failed to import: RuntimeError: the simulator is not installed"
    )
    assert isinstance(e.value, UnknownSuiteError)  # every handler of a bad suite= reports it
    for name in BUILTIN:
        assert suite_named(name).name == name
    with pytest.raises(SuiteLoadError, match="failed to import"):  # asked again: same error
        suite_named(broken)


def test_a_broken_suite_is_one_line_on_the_command_line(broken):
    from jepax.cli import _variant

    with pytest.raises(SystemExit, match="module jepax_test_broken_env failed to import"):
        _variant("collect", ["suite=broken"])
    assert _variant("collect", ["suite=cube"])[0] == "collect_single_task"


@pytest.mark.parametrize(
    "target, message",
    [
        ("jepax.envs.scenarios:JEPAX_SUITES", "has no attribute 'JEPAX_SUITES'"),
        ("jepax.envs.scenarios:Scenario", "neither a jepax.envs.suites.Suite"),
        ("jepax.envs.lewm:JEPAX_SUITES", "has no suite named 'odd' (it has pusht, tworoom"),
        ("jepax.envs.lewm", "a target is 'module:attribute'"),
    ],
)
def test_a_bad_target_is_named(monkeypatch, target, message):
    monkeypatch.setitem(REGISTRY, "odd", target)
    with pytest.raises(SuiteLoadError, match=message.replace("(", r"\(")):
        suite_named("odd")
    assert suite_named("tworoom").name == "tworoom"


def test_entry_points_are_named_by_their_suite_and_loaded_lazily(monkeypatch, broken):
    eps = (
        ("dot", "jepax.envs.lewm:JEPAX_SUITES", "dotpkg"),  # names no suite 'dot'
        ("pusht", "otherpkg:SUITE", "otherpkg"),  # a second claim on a built-in name
    )
    monkeypatch.setattr(suites, "_entry_points", lambda: eps)
    assert known_suites() == (*BUILTIN, "broken", "dot")
    with pytest.raises(SuiteLoadError, match="has no suite named 'dot'"):
        suite_named("dot")
    with pytest.raises(SuiteLoadError) as e:
        suite_named("pusht")
    assert str(e.value) == (
        "suite 'pusht' is registered more than once: jepax.envs.suites.REGISTRY "
        "(jepax.envs.lewm:JEPAX_SUITES); entry point of otherpkg (otherpkg:SUITE)"
    )
    assert suite_named("tworoom").name == "tworoom"  # the same module, another suite


PROBE = """
import json, sys
from jepax.envs.suites import known_suites, suite_named
names = known_suites()
listed = sorted(m for m in sys.modules if m.startswith("jepax.envs."))
suite_named("tworoom").collect_defaults
asked = sorted(m for m in sys.modules if m.startswith(("jepax.envs.", "mujoco", "gymnasium")))
print(json.dumps({"names": names, "listed": listed, "asked": asked}))
"""


def test_listing_suites_imports_no_env_module():
    out = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, check=True, timeout=120
    )
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert tuple(r["names"][: len(BUILTIN)]) == BUILTIN
    assert r["listed"] == ["jepax.envs.suites"]
    # asking for one suite imports its module, not the other suites' (nor any simulator)
    assert "jepax.envs.lewm" in r["asked"]
    assert not any(
        m.startswith(("jepax.envs.tabletop", "jepax.envs.pusher", "jepax.envs.lewm.tworoom"))
        for m in r["asked"]
    )
    assert not any(m.startswith(("mujoco", "gymnasium")) for m in r["asked"]), r["asked"]


def test_collect_help_survives_a_broken_suite(broken, capsys):
    from jepax.cli import main

    main(["collect", "--help"])
    out = capsys.readouterr().out
    assert "suite=pusht|tworoom|cube|reacher|pusher collects" in out
    assert "not loadable: broken" in out
