"""`jepax demo` end to end at the smoke preset, the report builder, and stage reuse."""

import json

import pytest

from jepax.cli import main


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    main(["demo", "suite=tabletop", "preset=smoke", f"out={out}", "arms=[visual,jepax]"])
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
    main(["demo", "suite=tabletop", "preset=smoke", f"out={demo}", "arms=[visual,jepax]"])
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


def test_lewm_demo_end_to_end(tmp_path, capfd, monkeypatch):
    """`jepax demo` (Two-Room, the default): probes, LeWM control, Tables 1-2; the corpus and
    the training runs have their own seeds; the report opens with the demo's scale."""
    from jepax.envs.lewm.swm import swm_available

    ok, why = swm_available()
    if not ok:
        pytest.skip(why)
    monkeypatch.delenv("JEPAX_DEBUG", raising=False)
    main(
        [
            "demo",
            "preset=smoke",
            f"out={tmp_path}",
            "arms=[visual,jepax,shuffle]",
            "data_seed=3",
            "seed=1",
            "steps=3",
        ]
    )
    assert json.loads((tmp_path / "corpus" / "manifest.json").read_text())["seed"] == 3
    for arm in ("visual", "jepax", "shuffle"):
        meta = json.loads((tmp_path / "runs" / arm / "meta.json").read_text())
        assert meta["seed"] == 1 and meta["training"]["steps"] == 3
        ev = tmp_path / "runs" / arm / "eval"
        f = json.loads((ev / "forecast.json").read_text())
        assert f["protocol"]["protocol"] == "singletask" and f["protocol"]["head"] == "residual"
        assert "effector_pos" in json.loads((ev / "decode.json").read_text())["r2"]
        c = json.loads((ev / "control.json").read_text())
        assert c["protocol"]["suite"] == "tworoom" and c["protocol"]["planner"] == "cem"
    assert (
        json.loads((tmp_path / "refs" / "expert" / "control.json").read_text())["success_pooled"]
        == 1.0
    )
    md = (tmp_path / "report" / "report.md").read_text()
    assert "Table 1 layout" in md and "Table 2 layout" in md and "Two-Room" in md
    assert "Table 5 layout" not in md  # no tabletop runs, no tabletop tables
    assert "**Scale.**" in md and "training seed 1" in md and "data seed 3" in md
    assert "## Training: budget and convergence of every run" in md
    # The console: one line per stage and the headline tables; what the stages' commands
    # print is in logs/, one file per stage.
    out, err = capfd.readouterr()
    stage_lines = [ln for ln in out.splitlines() if ln.startswith("[demo")]
    # collect; per arm train, 3 probes, 3 probes of the snapshot at step 1 (0.4 of 3 steps,
    # annealed over 1 more), control; refs; report
    stages = 1 + 3 * 8 + 2 + 1
    assert len(stage_lines) == stages + 1, stage_lines  # and the "done" line
    assert sum("latents jepax@1 ..." in ln for ln in stage_lines) == 1
    for arm in ("visual", "jepax", "shuffle"):  # the probe test judged every run
        snap = tmp_path / "runs" / arm / "eval" / "snapshots" / "step-000001"
        assert {"latents.npz", "forecast.json", "decode.json"} <= {p.name for p in snap.iterdir()}
        info = json.loads(
            (tmp_path / "runs" / arm / "snapshots" / "step-000001" / "config.json").read_text()
        )["jepax"]
        assert (info["cooldown_steps"], info["trained_steps"]) == (1, 2)
    assert "Probe test: from the model of 67% of the budget (the run at 33%, annealed" in md
    assert any("train jepax ..." in ln and "3/3 steps" in ln for ln in stage_lines)
    assert "jepax train:" not in out and "collect tworoom" not in out and not err.strip()
    assert "Table 1 layout" in out and "Table 2 layout" in out
    logs = {p.stem for p in (tmp_path / "logs").iterdir()}
    assert {"collect", "train-visual", "control-jepax", "report"} <= logs
    assert "jepax train:" in (tmp_path / "logs" / "train-jepax.log").read_text()
    # snapshot_control=true on the finished demo: only the snapshots' control is new, and the
    # report's verdicts now include the control test
    main(
        ["demo", "preset=smoke", f"out={tmp_path}", "arms=[visual,jepax,shuffle]", "data_seed=3"]
        + ["seed=1", "steps=3", "snapshot_control=true"]
    )
    out = capfd.readouterr().out
    assert "train jepax: reusing" in out and "control jepax: reusing" in out
    for arm in ("visual", "jepax", "shuffle"):
        snap = tmp_path / "runs" / arm / "eval" / "snapshots" / "step-000001" / "control.json"
        assert json.loads(snap.read_text())["protocol"]["planner"] == "cem"
    assert "Control test:" in (tmp_path / "report" / "report.md").read_text()


def test_lewm_demo_trains_its_arms_side_by_side(tmp_path, capfd, monkeypatch):
    """`jobs=2` (the tiny preset's default, conf/demo/tiny.yaml): each arm's train, probes and
    control in its own process; whole console lines; the same report."""
    from jepax.cli import compose
    from jepax.envs.lewm.swm import swm_available

    ok, why = swm_available()
    if not ok:
        pytest.skip(why)
    assert compose("demo", ["preset=tiny"]).jobs == 2
    monkeypatch.delenv("JEPAX_DEBUG", raising=False)
    argv = ["demo", "preset=smoke", f"out={tmp_path}", "steps=2", "snapshots=[]", "jobs=2"]
    main(argv)
    out = capfd.readouterr().out
    assert "2 jobs, 2 at a time" in out
    for arm in ("visual", "jepax"):
        assert (tmp_path / "runs" / arm / "eval" / "control.json").is_file()
        assert any(f"] train {arm}: " in ln and "2/2 steps" in ln for ln in out.splitlines())
    assert "Table 1 layout" in (tmp_path / "report" / "report.md").read_text()
    with pytest.raises(SystemExit, match="jobs must be an integer >= 1"):
        main([*argv[:-1], "jobs=0"])


def test_a_failing_stage_shows_the_end_of_its_log(tmp_path, capsys, monkeypatch):
    from jepax import commands
    from jepax.errors import UsageError
    from jepax.stages import Stages

    monkeypatch.delenv("JEPAX_DEBUG", raising=False)
    with Stages.start(tmp_path, False) as s, pytest.raises(UsageError, match="data="):
        s.run("train visual", None, commands.train, ["arm=visual", "preset=smoke"])
    out = capsys.readouterr().out
    assert "train visual ... failed after" in out and "logs/train-visual.log" in out
    assert "$ jepax train arm=visual preset=smoke" in out  # the log's tail, indented


def test_unknown_demo_suite(tmp_path):
    with pytest.raises(SystemExit, match="unknown suite"):
        main(["demo", "suite=atari", f"out={tmp_path}"])


# ------------------------------------------------------------------- report.html in a browser


def _chromium() -> str | None:
    import shutil

    return next(
        (c for c in ("chromium", "chromium-browser", "google-chrome") if shutil.which(c)), None
    )


_CHECK = """<script>
window.addEventListener('load', () => {
  const imgs = [...document.images];
  const bad = imgs.filter(i => !(i.complete && i.naturalWidth > 0)).length;
  document.body.setAttribute('data-images', imgs.length + ' ' + bad);
});
</script>"""


def _open_in_browser(page, tmp_path, screenshot=None) -> tuple[list[int], list[str]]:
    """Load `page` in headless Chromium: ([images, broken images], console messages)."""
    import re
    import subprocess

    browser = _chromium()
    probe = tmp_path / f"probe-{page.stem}.html"
    probe.write_text(page.read_text().replace("</body>", _CHECK + "</body>"))
    flags = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--enable-logging=stderr"]
    flags += ["--v=0", "--virtual-time-budget=5000"]
    r = subprocess.run(
        [*flags, "--dump-dom", probe.as_uri()], capture_output=True, text=True, timeout=120
    )
    counts = re.search(r'data-images="(\d+) (\d+)"', r.stdout)
    console = [ln for ln in r.stderr.splitlines() if ":CONSOLE" in ln]
    if screenshot is not None:
        subprocess.run(
            [*flags, f"--screenshot={screenshot}", "--window-size=1200,3000", page.as_uri()],
            capture_output=True,
            timeout=120,
        )
    return ([int(counts[1]), int(counts[2])] if counts else []), console


def test_report_html_is_self_contained_and_shows_report_json(demo):
    import re

    page = demo / "report" / "report.html"
    text = page.read_text()
    srcs = re.findall(r'<img [^>]*src="([^"]+)"', text)
    assert srcs and all(s.startswith("data:image/") for s in srcs), "every image inlined"
    assert "<script" not in text and "Control rollouts, paired" in text and "Provenance" in text
    numbers = json.loads((demo / "report" / "report.json").read_text())
    for arm, n in numbers["forecast_decode"].items():
        for v in n["drift"]:
            assert f"{v:.3f}" in text, (arm, v)  # Table 5's drift cells, as report.json has them
    assert "Table 5 layout" in text and "Table 4 layout" in text


def test_report_html_opens_in_a_headless_browser(demo, tmp_path):
    if _chromium() is None:
        pytest.skip("no Chromium (scripts/setup.sh installs Debian's chromium where apt works)")
    # The harness detects what it must: a broken image and a console error.
    bad = tmp_path / "bad.html"
    bad.write_text(
        "<html><body><img src='missing.png'><script>console.error('boom')</script></body></html>"
    )
    (n, broken), console = _open_in_browser(bad, tmp_path)
    assert (n, broken) == (1, 1) and any("boom" in c for c in console)
    shot = demo / "report" / "report_screenshot.png"
    (n, broken), console = _open_in_browser(demo / "report" / "report.html", tmp_path, shot)
    assert n >= 4 and broken == 0, (n, broken)
    assert console == []
    assert shot.is_file() and shot.stat().st_size > 10_000


def test_demo_budget_reaches_every_training_run():
    """`steps=` / `batch_size=` (else the preset's demo defaults) become each run's train
    overrides, and the scale note says them."""
    from omegaconf import OmegaConf

    from jepax.cli import compose
    from jepax.demo import DemoConfig, _train_overrides

    def demo_config(*overrides: str) -> DemoConfig:
        return OmegaConf.to_object(compose("demo", list(overrides)))

    tiny = ["train.steps=2736", "train.batch_size=32"]  # conf/demo/tiny.yaml
    assert _train_overrides(demo_config("preset=tiny")) == tiny
    assert demo_config().steps == 2736 and demo_config().preset == "tiny"
    assert (demo_config().snapshots, demo_config().snapshot_cooldown) == ([0.4], 0.1)
    assert _train_overrides(demo_config("preset=smoke")) == []
    assert demo_config("preset=tiny", "steps=100").steps == 100  # the command line wins
    both = _train_overrides(DemoConfig(preset="smoke", steps=5, batch_size=4))
    assert both == ["train.steps=5", "train.batch_size=4"]
