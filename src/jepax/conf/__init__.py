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
    """``overrides`` with each ``preset=<name>`` replaced by ``<group>=<name>`` for every
    group it selects, plus ``preset=<name>`` itself when the schema has a ``preset`` field
    (``field``). Raises ValueError for an unknown preset."""
    out: list[str] = []
    for o in overrides:
        key, _, value = o.partition("=")
        if key != "preset":
            out.append(o)
            continue
        if value not in PRESETS:
            raise ValueError(f"preset must be one of {', '.join(PRESETS)}, got {value!r}")
        out += [f"{g}={value}" for g in groups] + ([o] if field else [])
    return out


def compose(config_name: str, overrides: Sequence[str]):
    """The packaged primary config ``config_name`` with Hydra ``overrides`` (its schemas
    registered in Hydra's ConfigStore beforehand); Hydra's exception for a bad override."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module

    with initialize_config_module("jepax.conf", version_base=None):
        return hydra_compose(config_name=config_name, overrides=list(overrides))
