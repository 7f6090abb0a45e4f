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


def test_bench_train_step_at_another_frame_and_patch_size(tmp_path):
    args = ["--arms", "visual", "--set", "model.vision.image_size=56"]
    out = run_bench(
        "bench_train_step.py", *args, "--set", "model.vision.patch_size=14", cwd=tmp_path
    )
    assert "image=56px patch=14px" in out
    res = json.loads((tmp_path / "bench_train_step.json").read_text())
    assert res["overrides"] == ["model.vision.image_size=56", "model.vision.patch_size=14"]
    assert res["seconds_per_step"]["visual"] > 0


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
    out = run_bench(
        "train_throughput.py",
        *("--corpus", str(smoke_corpus), "--threads", "1", "--out", "out.json"),
        *("--window-run", "4", "1"),
        cwd=tmp_path,
    )
    res = json.loads((tmp_path / "out.json").read_text())
    assert res["complete"] and res["window_run"] == [1, 4]
    rows, T = res["rows"], res["window_frames"]
    arms = ("visual", "jepax")
    assert rows.keys() == {
        f"{arm}/{where}{suffix}"
        for arm in arms
        for where in ("memory", "loader")
        for suffix in ("", "/k4")
    } | {"swm_visual"}
    for arm in arms:
        for suffix, k in (("", 1), ("/k4", 4)):
            mem, load = rows[f"{arm}/memory{suffix}"], rows[f"{arm}/loader{suffix}"]
            assert mem["window_run"] == load["window_run"] == k
            assert mem["windows_per_s"] > 0 and 0 < load["efficiency"]
            assert mem["ratio_vs_k1"] > 0 and load["ratio_vs_k1"] > 0
            assert_roofline(mem, res["peak"])
        one, four = rows[f"{arm}/memory"], rows[f"{arm}/memory/k4"]
        assert one["ratio_vs_k1"] == 1.0
        assert abs(four["ratio_vs_k1"] - four["s_per_step"] / one["s_per_step"]) < 1e-12
        # batch_size windows a step either way, the k-run one with each frame encoded once
        assert abs(four["windows_per_s"] * four["s_per_step"] - res["batch"]) < 1e-6
        assert one["frames_per_window"] == T > four["frames_per_window"] >= (4 + T - 1) / 4
        assert four["flops"] < one["flops"]
    # JEPA-x adds the physical encoder and its predictions to the visual model's work
    assert rows["jepax/memory"]["flops"] > rows["visual/memory"]["flops"]
    assert "visual/memory/k4" in out and "time vs k=1" in out
    swm = rows["swm_visual"]
    if importlib.util.find_spec("stable_worldmodel") is not None:
        assert swm["ratio_vs_swm"] > 0
        assert_roofline(swm, res["peak"])
        for key, row in rows.items():
            if "/memory" in key:
                assert abs(row["ratio_vs_swm"] - row["s_per_step"] / swm["s_per_step"]) < 1e-12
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
