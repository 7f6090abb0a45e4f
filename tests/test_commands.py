"""`jepax.commands`: every command a function of its composed config; the demo's and the
sweep's stages call those functions (not argv through the CLI), composed the CLI's way."""

from __future__ import annotations

import dataclasses

import pytest

from jepax import commands
from jepax.cli import COMMANDS, compose
from jepax.errors import UsageError


def test_every_cli_command_is_a_command_function():
    assert set(commands.STAGE_COMMANDS) | {"demo", "sweep"} == set(COMMANDS)
    for name, cmd in COMMANDS.items():
        assert isinstance(cmd, commands.Command) and cmd.name == name
        assert dataclasses.is_dataclass(cmd.schema())  # the keys `--help` lists


def test_configure_is_the_command_lines_composition():
    overrides = ["arm=jepax", "preset=tiny", "data=/nowhere", "train.epochs=2"]
    cfg = commands.train.configure(overrides)
    assert cfg == compose("train", overrides)
    assert cfg.train.steps is None and cfg.train.epochs == 2  # the CLI's epoch-budget rule
    assert commands.train.configure(["preset=tiny"]).train.steps == 2736  # the preset's


def test_commands_raise_exceptions_and_never_exit():
    with pytest.raises(UsageError, match="train.batch_size must be an integer >= 1"):
        commands.train.configure(["preset=smoke", "train.batch_size=0"])
    with pytest.raises(UsageError, match="bad arguments"):
        commands.train.configure(["train.no_such_key=1"])
    with pytest.raises(UsageError, match="preset must be one of"):
        commands.report.configure(["preset=huge"])
    with pytest.raises(UsageError, match="a list of key=value strings, got the string 'arm=x'"):
        commands.train.configure("arm=x")
    with pytest.raises(UsageError, match="jepax train needs data="):
        commands.train(commands.train.configure(["preset=smoke"]))
    with pytest.raises(UsageError, match="jepax report needs runs="):
        commands.report(commands.report.configure([]))
    # The CLI's compose turns the same into one line and an exit.
    with pytest.raises(SystemExit, match="preset must be one of"):
        compose("report", ["preset=huge"])


def test_a_stage_calls_the_command_function_with_its_composed_config(tmp_path, monkeypatch):
    """``Stages.run`` composes the stage's config like the CLI, calls the function in this
    process, returns its result, and logs the command line that reruns the stage."""
    from jepax.stages import Stages

    monkeypatch.delenv("JEPAX_DEBUG", raising=False)
    seen = []

    def fake_train(cfg):
        seen.append(cfg)
        print("training ...")
        return tmp_path / "run"

    train = dataclasses.replace(commands.train, run=fake_train)
    s = Stages(tmp_path)
    overrides = ["arm=regress", "preset=tiny", f"out={tmp_path / 'run'}"]
    assert s.run("train regress", None, train, overrides) == tmp_path / "run"
    assert seen == [commands.train.configure(overrides)]  # one call, the CLI's config
    log = (tmp_path / "logs" / "train-regress.log").read_text()
    assert f"$ jepax train arm=regress preset=tiny out={tmp_path / 'run'}\n" in log
    assert "training ..." in log
    # Done is not run again; a command with a reuse check composes to check what it reuses.
    (tmp_path / "done").touch()
    checked = []
    train = dataclasses.replace(train, reuse=lambda cfg, done: checked.append((cfg.arm, done)))
    assert s.run("train regress", tmp_path / "done", train, overrides) is None
    assert len(seen) == 1 and checked == [("regress", tmp_path / "done")]
    with pytest.raises(UsageError, match="no_such_key"):  # checked, so never silently skipped
        s.run("train regress", tmp_path / "done", train, ["no_such_key=1"])
    plain = dataclasses.replace(train, reuse=None)  # no check: skipped without composing
    assert s.run("train regress", tmp_path / "done", plain, ["no_such_key=1"]) is None


def test_a_stage_with_a_bad_override_fails_like_the_command_line(tmp_path, monkeypatch):
    from jepax.stages import Stages

    monkeypatch.delenv("JEPAX_DEBUG", raising=False)
    with pytest.raises(UsageError, match="steps must be an integer >= 1"):
        Stages(tmp_path).run("train x", None, commands.train, ["preset=smoke", "train.steps=0"])
    assert (
        "$ jepax train preset=smoke train.steps=0"
        in (tmp_path / "logs" / "train-x.log").read_text()
    )


def test_the_library_composition_is_the_same_path():
    """`jepax.train.compose_config` (the library's entry) and the command's ``configure``
    compose through `jepax.conf.compose`: the same config for the same request."""
    from jepax.train import compose_config

    for preset in ("smoke", "paper"):
        extra = ["arm=shuffle", "train.epochs=3", "model.history=2"]
        assert compose_config(preset, extra) == commands.train.configure(
            [f"preset={preset}", *extra]
        )
    with pytest.raises(ValueError, match="preset must be one of"):
        compose_config("huge")


def test_a_pipeline_family_brings_its_own_demo_or_is_refused(monkeypatch, tmp_path):
    """`jepax demo` runs the family's demo: a built-in one (`jepax.demo.DEMOS`), else the
    pipeline's own ``demo(config, suite)`` (an entry-point family), else one line."""
    import jepax.demo as demo_module

    class Plain:
        name = "plugin"

    class WithDemo(Plain):
        def demo(self, c, suite):
            return (c.out, suite.name)

    overrides = ["suite=tworoom", f"out={tmp_path / 'd'}"]
    monkeypatch.setattr(demo_module, "pipeline_of", lambda suite: WithDemo())
    assert demo_module.demo(demo_module.demo.configure(overrides)) == (
        str(tmp_path / "d"),
        "tworoom",
    )
    monkeypatch.setattr(demo_module, "pipeline_of", lambda suite: Plain())
    with pytest.raises(UsageError, match="the 'plugin' pipeline of suite 'tworoom' has no demo"):
        demo_module.demo(demo_module.demo.configure(overrides))
