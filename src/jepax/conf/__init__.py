"""The packaged Hydra configs: one primary config per command
(`jepax.commands.Command.config`) and, for each preset, one ``<group>/<preset>.yaml`` in every
group that ``preset=`` selects."""

PRESETS = ("smoke", "tiny", "paper")
"""The presets, listed once: sizes only, never code paths (tests/test_cli_help.py checks that
every preset group has exactly these files)."""
