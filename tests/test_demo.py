"""`jepax demo` end to end at the smoke preset, the report builder, and stage reuse."""

import json

import pytest

from jepax.cli import main


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    main(["demo", "preset=smoke", f"out={out}", "arms=[visual,jepax]"])
    return out


def test_demo_writes_every_stage(demo):
    assert (demo / "corpus" / "manifest.json").exists()
    assert (demo / "action_prior" / "action_prior" / "weights.pt").exists()
    for arm in ("visual", "jepax"):
        ev = demo / "runs" / arm / "eval"
        for f in ("latents.npz", "forecast.json", "decode.json", "control.json"):
            assert (ev / f).exists(), f
        assert list((ev / "videos").glob("*.gif"))
        assert (ev / "imagine.json").exists() and (ev / "imagine.png").exists()
    for ref in ("random", "expert"):
        assert (demo / "refs" / ref / "control.json").exists()
    md = (demo / "report" / "report.md").read_text()
    assert "Table 5 layout" in md and "Table 4 layout" in md and "JEPA-x" in md
    numbers = json.loads((demo / "report" / "report.json").read_text())
    assert set(numbers["forecast_decode"]) == {"visual", "jepax"}
    assert numbers["control"]["Expert"]["overall"] == [1.0]
    assert (demo / "report" / "figures" / "drift_vs_horizon.png").exists()
    assert (demo / "report" / "figures" / "control_per_family.png").exists()
    assert (demo / "report" / "figures" / "imagine_jepax_seed0.png").exists()


def test_second_run_reuses_finished_stages(demo, capsys):
    before = (demo / "runs" / "jepax" / "eval" / "control.json").stat().st_mtime_ns
    main(["demo", "preset=smoke", f"out={demo}", "arms=[visual,jepax]"])
    text = capsys.readouterr().out
    assert "collect: reusing" in text and "control jepax: reusing" in text
    assert (demo / "runs" / "jepax" / "eval" / "control.json").stat().st_mtime_ns == before


def test_report_numbers_match_the_probe_files(demo, tmp_path):
    runs = [str(demo / "runs" / a) for a in ("visual", "jepax")]
    main(["report", f"runs=[{','.join(runs)}]", f"out={tmp_path}"])
    numbers = json.loads((tmp_path / "report.json").read_text())
    for arm in ("visual", "jepax"):
        f = json.loads((demo / "runs" / arm / "eval" / "forecast.json").read_text())
        assert numbers["forecast_decode"][arm]["drift"] == [f["drift_mean"]]
        c = json.loads((demo / "runs" / arm / "eval" / "control.json").read_text())
        label = {"visual": "Visual", "jepax": "JEPA-x"}[arm]
        assert numbers["control"][label]["overall"] == [c["success"]["overall"]]


def test_report_rejects_a_directory_that_is_not_a_run(tmp_path):
    with pytest.raises(SystemExit, match="config.yaml"):
        main(["report", f"runs=[{tmp_path}]", f"out={tmp_path / 'r'}"])
