"""`jepax show`: what a run or a corpus is, in a few lines."""

from __future__ import annotations

import json

import pytest

from jepax.cli import main
from jepax.data.corpus import read_manifest
from jepax.identity import corpus_fingerprint


def test_show_run_and_corpus(smoke_run, smoke_corpus, capsys):
    main(["show", f"run={smoke_run}"])
    out = capsys.readouterr().out
    meta = json.loads((smoke_run / "meta.json").read_text())
    assert "arm visual, preset smoke, seed 0" in out
    assert meta["corpus_fingerprint"] in out and "finished" in out
    assert "eval: none yet" in out or "eval: drift" in out
    main(["show", f"corpus={smoke_corpus}"])
    out = capsys.readouterr().out
    m = read_manifest(smoke_corpus)
    assert corpus_fingerprint(m) in out and f"{m['counts']['episodes']} episodes" in out
    assert "collected with seed 0" in out and "no collect.json" not in out


def test_show_needs_exactly_one_target(tmp_path):
    with pytest.raises(SystemExit, match="one of run="):
        main(["show"])
    with pytest.raises(SystemExit, match="not a `jepax train` run directory"):
        main(["show", f"run={tmp_path}"])


def test_library_code_raises_an_exception_and_only_the_cli_exits():
    from jepax.errors import UsageError
    from jepax.show import ShowConfig, show
    from jepax.sweep import SweepConfig, run_sweep

    # A notebook or a launcher catches these like any exception (no SystemExit from a library).
    with pytest.raises(UsageError, match="jepax show needs one of run="):
        show(ShowConfig())
    with pytest.raises(UsageError, match="jepax sweep needs data="):
        run_sweep(SweepConfig())
    assert not issubclass(UsageError, SystemExit)
    # The command line turns them into one line and exit status 1.
    with pytest.raises(SystemExit) as e:
        main(["show"])
    assert e.value.code.startswith("jepax show needs one of run=")
