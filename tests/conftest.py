"""Shared fixtures: a real smoke corpus, collected once per test session."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def smoke_corpus(tmp_path_factory):
    """A corpus made by `jepax collect preset=smoke` (3 configurations, 32 px, ~15 s)."""
    from jepax.cli import main

    out = tmp_path_factory.mktemp("smoke_corpus")
    main(["collect", "preset=smoke", f"out={out}"])
    return out
