"""Every script in benchmarks/ runs in its --smoke mode and writes the numbers it promises.

These are not timed tests: they only keep the benchmark scripts from rotting as the code they
drive changes. Each runs as a subprocess, the way a user runs it (~45 s in all on 2 cores).
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def run_bench(script: str, *args: str, cwd: Path) -> str:
    """Run ``benchmarks/<script> --smoke *args`` in ``cwd``; return its stdout."""
    proc = subprocess.run(
        [sys.executable, str(BENCH / script), "--smoke", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, (
        f"{script} exited {proc.returncode}\n--- stdout\n{proc.stdout}\n--- stderr\n{proc.stderr}"
    )
    return proc.stdout


def assert_roofline(row: dict, peak: dict) -> None:
    """A row's roofline figures agree with each other and with the measured peak."""
    assert row["flops"] > 0 and peak["flops_per_s"] > 0
    seconds = row.get("median_s", row.get("s_per_step"))
    assert abs(row["achieved_flops_per_s"] * seconds / row["flops"] - 1) < 1e-9
    assert (
        abs(row["fraction_of_peak"] * peak["flops_per_s"] / row["achieved_flops_per_s"] - 1) < 1e-9
    )


def test_roofline_counts_matmuls_and_cpu_attention():
    sys.path.insert(0, str(BENCH))
    import torch
    from roofline import count_flops, measured_peak, roofline
    from torch.utils.flop_counter import sdpa_backward_flop_count, sdpa_flop_count

    a, b = torch.randn(64, 128), torch.randn(128, 32)
    assert count_flops(lambda: a @ b) == 2 * 64 * 128 * 32
    q = torch.randn(2, 4, 16, 8, requires_grad=True)
    attention = torch.nn.functional.scaled_dot_product_attention
    s = tuple(q.shape)  # the CPU kernel is counted like PyTorch's CUDA ones, both directions
    assert count_flops(lambda: attention(q, q, q).sum().backward()) == sdpa_flop_count(
        s, s, s
    ) + sdpa_backward_flop_count(s, s, s, s)
    peak = measured_peak(torch.device("cpu"), size=256, repeats=2)
    assert peak["dtype"] == "float32" and peak["flops_per_s"] > 0
    r = roofline(10**9, 0.5, peak)
    assert r["achieved_flops_per_s"] == 2e9 and r["fraction_of_peak"] == 2e9 / peak["flops_per_s"]


def test_collect_throughput(tmp_path):
    run_bench("collect_throughput.py", "--out", "out.json", cwd=tmp_path)
    rows = json.loads((tmp_path / "out.json").read_text())
    assert len(rows) == 1
    keys = {"image_size", "workers", "episodes", "episodes_per_hour", "ratio_vs_1_process"}
    assert keys <= rows[0].keys()
    assert rows[0]["episodes_per_hour"] > 0 and rows[0]["ratio_vs_1_process"] == 1.0


def test_bench_train_step(tmp_path):
    run_bench("bench_train_step.py", "--threads", "1", "--out", "out.json", cwd=tmp_path)
    res = json.loads((tmp_path / "out.json").read_text())
    assert res["preset"] == "smoke"
    assert {"visual", "jepax"} <= res["seconds_per_step"].keys()
    assert all(t > 0 for t in res["seconds_per_step"].values())


def test_plan_latency(tmp_path):
    out = run_bench("plan_latency.py", cwd=tmp_path)
    rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    assert [r["planner"] for r in rows] == ["cem", "zcem"]
    for r in rows:
        assert r["model"] == "smoke" and r["median_s"] > 0 and len(r["times_s"]) == 1


def test_window_loading(tmp_path, smoke_corpus):
    out = run_bench(
        "window_loading.py", "--corpus", str(smoke_corpus), "--out", "out.json", cwd=tmp_path
    )
    res = json.loads((tmp_path / "out.json").read_text())
    rows = {"h5py", "getitem", "loader_w0", "loader_w2", "segments_w0", "segments_w2"}
    assert res["rows"].keys() == rows
    assert res["rows"]["h5py"]["ratio_vs_h5py"] == 1.0
    for r in res["rows"].values():
        assert r["windows_per_s"] > 0
    assert "vs plain h5py" in out


def test_plan_vs_swm(tmp_path):
    out = run_bench("plan_vs_swm.py", "--out", "out.json", cwd=tmp_path)
    res = json.loads((tmp_path / "out.json").read_text())
    rows = res["rows"]
    assert rows.keys() == {"jepax_cem", "jepax_zcem", "swm_cem"}
    for name in ("jepax_cem", "jepax_zcem"):
        assert rows[name]["median_s"] > 0
        assert_roofline(rows[name], res["peak"])
    if importlib.util.find_spec("stable_worldmodel") is None:
        assert "skipped" in rows["swm_cem"] and "swm_cem    skipped:" in out
        pytest.skip("stable-worldmodel not installed: only the jepax rows ran")
    assert res["swm_version"] == "0.1.1"
    assert rows["swm_cem"]["median_s"] > 0 and rows["swm_cem"]["ratio_vs_jepax_cem"] > 0


def test_collect_lewm_throughput(tmp_path):
    from jepax.envs.lewm.swm import swm_available

    ok, why = swm_available()
    if not ok:
        pytest.skip(why)
    run_bench("collect_lewm_throughput.py", "--envs", "tworoom", "--out", "out.json", cwd=tmp_path)
    rows = json.loads((tmp_path / "out.json").read_text())
    assert [r["env"] for r in rows] == ["tworoom"]
    assert rows[0]["episodes_per_hour"] > 0 and rows[0]["ratio_vs_first_size"] == 1.0


def test_control_batch(tmp_path):
    run_bench("control_batch.py", "--out", "out.json", cwd=tmp_path)
    res = json.loads((tmp_path / "out.json").read_text())
    assert res["batch"] == 2 and set(res["plans_per_s"]) == {"sequential", "batched"}
    assert res["ratio_batched_vs_sequential"] > 0 and 0 <= res["same_plan"] <= 2


def test_train_throughput(smoke_corpus, tmp_path):
    run_bench(
        "train_throughput.py",
        *("--corpus", str(smoke_corpus), "--threads", "1", "--out", "out.json"),
        cwd=tmp_path,
    )
    res = json.loads((tmp_path / "out.json").read_text())
    rows = res["rows"]
    for arm in ("visual", "jepax"):
        assert rows[f"{arm}/memory"]["windows_per_s"] > 0
        assert 0 < rows[f"{arm}/loader"]["efficiency"]
        assert_roofline(rows[f"{arm}/memory"], res["peak"])
    # JEPA-x adds the physical encoder and its predictions to the visual model's work
    assert rows["jepax/memory"]["flops"] > rows["visual/memory"]["flops"]
    swm = rows["swm_visual"]
    if importlib.util.find_spec("stable_worldmodel") is not None:
        assert swm["ratio_vs_swm"] > 0
        assert_roofline(swm, res["peak"])
    else:
        assert "skipped" in swm


@pytest.mark.slow
def test_train_ab(smoke_corpus, tmp_path):
    repo = BENCH.parent
    proc = subprocess.run(
        ["bash", str(BENCH / "train_ab.sh"), str(repo), str(repo), str(smoke_corpus), "2"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "PRESET": "smoke"},
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = proc.stdout.splitlines()
    assert [ln.split()[0] for ln in lines] == ["visual", "jepax"], proc.stdout
    assert all("B/A" in ln for ln in lines)


def test_train_step_profile(tmp_path):
    run_bench(
        "train_step_profile.py",
        "--threads",
        "1",
        "--arms",
        "visual",
        "--out",
        "o.json",
        cwd=tmp_path,
    )
    res = json.loads((tmp_path / "o.json").read_text())
    row = res["rows"]["visual"]
    assert abs(sum(row["fractions"].values()) - 1.0) < 1e-6
    assert row["fractions"]["matmul"] > 0 and row["math_over_default"] > 0
