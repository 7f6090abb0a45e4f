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
    groups = COMMANDS[command][1]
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
