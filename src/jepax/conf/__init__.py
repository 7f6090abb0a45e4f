"""The packaged Hydra configs: one primary config per command
(`jepax.commands.Command.config`) and, for each preset, one ``<group>/<preset>.yaml`` in every
group that ``preset=`` selects; `compose`, the one way they are composed (the commands',
`jepax.commands.compose`, and `jepax.train.compose_config` go through it)."""

from __future__ import annotations

from collections.abc import Sequence

PRESETS = ("smoke", "tiny", "paper")
"""The presets, listed once: sizes only, never code paths (tests/test_cli_help.py checks that
every preset group has exactly these files)."""

DEFAULT_PRESET = "tiny"
"""The preset of every command given no ``preset=`` (the CPU-sized one); the schemas' ``preset``
fields default to it and `expand_presets` selects it for every preset group."""


def expand_presets(overrides: Sequence[str], groups: Sequence[str], field: bool) -> list[str]:
    """``overrides`` with ``preset=<name>`` (the last one given, else `DEFAULT_PRESET`)
    replaced by ``<group>=<name>`` for every group it selects, plus ``preset=<name>`` itself
    when the schema has a ``preset`` field (``field``): the one way a preset is set, for every
    command (the primary configs leave their preset groups ``???``); a group the overrides
    select by name (``model=smoke``) keeps that choice. A command with neither
    groups nor the field gets a given ``preset=`` through unchanged (its schema refuses it).
    Raises ValueError for an unknown preset."""
    given = [o.partition("=")[2] for o in overrides if o.partition("=")[0] == "preset"]
    out = [o for o in overrides if o.partition("=")[0] != "preset"]
    value = given[-1] if given else DEFAULT_PRESET
    if value not in PRESETS:
        raise ValueError(f"preset must be one of {', '.join(PRESETS)}, got {value!r}")
    if not groups and not field:
        return list(overrides)
    chosen = {o.partition("=")[0] for o in out}  # a group set by name wins over the preset
    picked = [f"{g}={value}" for g in groups if g not in chosen]
    return out + picked + ([f"preset={value}"] if field else [])


def compose(config_name: str, overrides: Sequence[str]):
    """The packaged primary config ``config_name`` with Hydra ``overrides`` (its schemas
    registered in Hydra's ConfigStore beforehand); Hydra's exception for a bad override."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module

    with initialize_config_module("jepax.conf", version_base=None):
        return hydra_compose(config_name=config_name, overrides=list(overrides))
