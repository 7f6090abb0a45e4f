"""`jepax <command> --help`: every command lists its keys, types, defaults and docstrings."""

from __future__ import annotations

import pytest

from jepax.cli import COMMANDS, main


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_has_a_help_listing_its_keys(command, capsys):
    main([command, "--help"])
    out = capsys.readouterr().out
    assert out.startswith(f"jepax {command}:") and "keys (key=value):" in out
    assert "default" in out
    groups = COMMANDS[command].groups
    if groups:
        assert "presets (preset=<name>" in out and "smoke" in out and "paper" in out


def test_help_shows_nested_keys_with_their_docstrings(capsys):
    main(["train", "--help"])
    out = capsys.readouterr().out
    assert "  train.steps (int | None, default None)" in out
    assert "Budget in optimizer steps" in out
    assert "  train.optim.lr (float, default 7e-05)" in out
    main(["sweep", "-h"])
    assert "  seeds (list[int], default [0, 1, 2])" in capsys.readouterr().out


def test_help_of_an_unknown_command_is_one_line():
    with pytest.raises(SystemExit, match="unknown command 'trian'"):
        main(["trian", "--help"])


def test_presets_are_listed_once_and_every_preset_group_has_each():
    """`jepax.conf.PRESETS` is the one list: every group a command's `preset=` selects holds
    exactly one file per preset, so a preset is added in one place per group."""
    from importlib.resources import files

    from jepax.cli import COMMANDS
    from jepax.conf import PRESETS

    conf = files("jepax.conf")
    from jepax.pipelines import pipelines

    variants = [(c.config, c.groups) for c in COMMANDS.values()]
    variants += [v for p in pipelines().values() for c in COMMANDS if (v := p.config(c))]
    groups = {g for _, gs in variants for g in gs}
    assert {"demo", "collect_single_task", "control_single_task"} <= groups
    for g in sorted(groups):
        have = sorted(p.name.removesuffix(".yaml") for p in conf.joinpath(g).iterdir())
        assert have == sorted(PRESETS), (g, have)
