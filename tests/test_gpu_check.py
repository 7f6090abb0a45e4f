"""The GPU check (benchmarks/gpu_check.sh) without a GPU: the CUDA choices it measures (bf16
autocast, fused AdamW, the paper preset built on the meta device), its JSON report, the
bundle's slim wheels, the script's files with its time budget spent, and (slow) its CPU dry run
on a bare Python, end to end (`bash scripts/gpu_dry_run.sh` builds that Python first)."""

from __future__ import annotations

import base64
import contextlib
import hashlib
import importlib.util
import json
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from torch.utils.data import default_collate

from jepax.objectives import TrainingSystem
from jepax.testing import SyntheticWindows
from jepax.train import _precision, compiled_modules, compose_config, optimizer_kernel

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"


def _module(name: str):
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _shapes(m: torch.nn.Module) -> list[tuple[str, tuple[int, ...]]]:
    return [(n, tuple(p.shape)) for n, p in m.named_parameters()]


@pytest.mark.parametrize("arm", ["visual", "jepax"])
def test_paper_preset_builds_on_the_meta_device_as_on_the_cpu(arm):
    cfg = compose_config("paper")
    loss = OmegaConf.to_object(cfg.train.loss)
    cpu = TrainingSystem(cfg.model, loss, arm)
    with torch.device("meta"):
        meta = TrainingSystem(cfg.model, loss, arm)
    assert all(p.is_meta for p in meta.parameters())
    assert _shapes(meta) == _shapes(cpu)
    n = sum(p.numel() for p in meta.parameters())
    assert n == sum(p.numel() for p in cpu.parameters()) > 5_000_000
    mods = compiled_modules(meta)  # what `--compile on` compiles: present, compiled lazily
    assert mods and all(any(True for _ in m.parameters()) for m in mods)
    for m in mods:
        m.compile()


def test_the_throughput_stepper_builds_the_paper_step_on_the_meta_device():
    tt = _module("train_throughput")
    cfg = compose_config("paper")
    step = tt.Stepper(cfg, "jepax", torch.device("meta"), compile_=False)
    assert all(p.is_meta for p in step.system.parameters())
    assert step.bf16 is False  # not a CUDA device
    assert step.opt.defaults["foreach"] is True and not step.opt.defaults.get("fused")
    assert cfg.train.batch_size == 256 and cfg.model.vision.image_size == 224


def _synthetic_batch(cfg, n: int) -> dict:
    ds = SyntheticWindows(
        num_windows=n, image_size=cfg.model.vision.image_size, history=cfg.model.history, seed=0
    )
    return default_collate([ds[i] for i in range(n)])


@pytest.mark.parametrize("arm", ["visual", "jepax"])
def test_the_paper_step_runs_forward_backward_and_adamw_on_the_meta_device(arm, monkeypatch):
    """Every shape of the paper-preset step (224 px, ViT-Tiny/14, the physical branch) through
    forward, backward, clipping and AdamW, at no compute: what the GPU runs at batch 256."""
    tt = _module("train_throughput")
    autocast = torch.autocast  # SIGReg's float32 region names its device; meta has no autocast

    def no_meta_autocast(device_type, *args, **kwargs):
        if device_type == "meta":
            return contextlib.nullcontext()
        return autocast(device_type, *args, **kwargs)

    monkeypatch.setattr(torch, "autocast", no_meta_autocast)
    cfg = compose_config("paper")
    meta = torch.device("meta")
    step = tt.Stepper(cfg, arm, meta, compile_=False)
    step({k: v.to(meta) for k, v in _synthetic_batch(cfg, 2).items()})
    grads = [p.grad for p in step.system.parameters() if p.requires_grad]
    assert all(g is not None and g.is_meta for g in grads)
    assert len(step.opt.state) == len(grads)
    assert all(s["exp_avg"].is_meta for s in step.opt.state.values())


def test_the_steps_run_under_bf16_autocast():
    """The CUDA step's bf16 autocast, on the CPU's autocast (smoke preset): the dtypes of jepax's
    step and of swm's LeWM step mix without error and the weights move."""
    tt = _module("train_throughput")
    cfg = compose_config("smoke")
    cpu = torch.device("cpu")
    batch = _synthetic_batch(cfg, 4)
    for arm in ("visual", "jepax"):
        step = tt.Stepper(cfg, arm, cpu, compile_=False, bf16=True)
        before = [p.detach().clone() for p in step.system.parameters()]
        step(batch)
        after = list(step.system.parameters())
        assert all(torch.isfinite(p).all() for p in after)
        assert any(not torch.equal(a, b) for a, b in zip(after, before, strict=True))
    swm, why = tt.swm_stepper(cfg, cpu, bf16=True)
    if swm is None:
        pytest.skip(why)
    swm(tt.swm_batch(batch, cfg))


def test_a_cuda_device_selects_fused_adamw_and_bf16_autocast(monkeypatch):
    tt = _module("train_throughput")
    cuda = torch.device("cuda")
    assert optimizer_kernel("auto", cuda) == "fused"
    assert optimizer_kernel("auto", torch.device("cpu")) == "foreach"
    assert optimizer_kernel("foreach", cuda) == "foreach"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: True)
    assert tt.bf16_autocast(cuda) is True
    assert tt.bf16_autocast(torch.device("cpu")) is False
    assert _precision("auto") == "bf16-mixed"
    assert _precision("32-true") == "32-true"
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: False)
    assert tt.bf16_autocast(cuda) is False
    assert _precision("auto") == "32-true"


def _write(path: Path, doc) -> str:
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return str(path)


def test_the_report_records_each_step_and_marks_the_aims(tmp_path, capsys):
    rep = _module("gpu_check_report")
    out = tmp_path / "out"
    out.mkdir()
    w = tmp_path / "work"
    w.mkdir()
    rows_off = {
        "visual/memory": {"s_per_step": 0.1, "windows_per_s": 2560.0},
        "visual/loader": {"s_per_step": 0.2, "windows_per_s": 1280.0, "efficiency": 0.5},
        "swm_visual": {"s_per_step": 0.25, "windows_per_s": 1024.0, "ratio_vs_swm": 0.4},
    }
    meta = {"preset": "paper", "batch": 256, "image_size": 224}
    off = _write(w / "off.json", {**meta, "rows": rows_off})
    on = {"visual/memory/compiled": {"s_per_step": 0.05, "windows_per_s": 5120.0}}
    rep.record(str(out / "train_throughput.json"), "compile_off", "0", "40", off)
    rep.record(
        str(out / "train_throughput.json"),
        "compile_on/visual",
        "0",
        "50",
        _write(w / "on.json", {**meta, "rows": on}),
    )
    rep.record(str(out / "train_throughput.json"), "compile_on/jepax", "124", "60", str(w / "x"))
    cem = {"planner": "cem", "samples": 300, "iterations": 30, "model": "paper", "median_s": 0.3}
    rep.record(
        str(out / "planning.json"), "plan_latency", "0", "9", _write(w / "p.jsonl", json.dumps(cem))
    )
    ctrl = _write(w / "c.json", {"batch": 16, "ratio_batched_vs_sequential": 3.0})
    rep.record(str(out / "planning.json"), "control_batch", "0", "9", ctrl)
    rates = {"loader_w0": {"windows_per_s": 900.0}, "loader_w16": {"windows_per_s": 6e3}}
    loading = {"complete": True, "rows": rates}
    rep.record(str(out / "window_loading.json"), "lz4", "0", "20", _write(w / "l.json", loading))

    train = json.loads((out / "train_throughput.json").read_text())
    assert train["compile_on/jepax"] == {"rc": 124, "seconds": 60, "cut": True, "result": None}
    assert train["compile_off"]["result"]["rows"] == rows_off

    rep.summary(str(out))
    doc = json.loads((out / "summary.json").read_text())
    by = {r["measurement"]: r for r in doc["rows"]}
    assert by["jepax Visual step / swm LeWM step (compile off)"]["verdict"] == "met"
    compiled = by["jepax Visual step / swm LeWM step (compiled)"]
    assert compiled["value"] == "0.20" and compiled["verdict"] == "met"
    assert by["cem plan 300x30 (paper), median"]["verdict"] == "met"
    assert by["batched / sequential control (batch 16)"]["verdict"] == "NOT met"
    loader = by["loader lz4 loader_w16 windows/s"]
    assert loader["verdict"] == "met" and "5120" in loader["aim"]  # the compiled step's demand
    assert by["train jepax/memory/compiled windows/s (paper b256 224px)"]["value"] == "not measured"
    assert by["collect lz4"]["value"] == "not measured"
    assert doc["steps"]["train_throughput.compile_on/jepax"]["cut"] is True
    assert "GPU check summary" in capsys.readouterr().out


def _wheel(path: Path, files: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
        z.writestr("pkg-1.0.dist-info/RECORD", "stale\n")
    return path


def _record_ok(wheel: Path) -> set[str]:
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        for line in z.read("pkg-1.0.dist-info/RECORD").decode().splitlines():
            name, digest, size = line.split(",")
            if name.endswith("RECORD"):
                continue
            data = z.read(name)
            want = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
            assert digest == f"sha256={want}" and int(size) == len(data)
    return names - {"pkg-1.0.dist-info/RECORD"}


def test_the_slim_wheels_keep_what_the_check_reads_with_a_fresh_record(tmp_path):
    slim = _module("gpu_bundle_slim")
    a = "metaworld/assets/"
    keep = {
        "metaworld/__init__.py": b"",
        "metaworld/envs/x.py": b"",
        a + "scene/basic_scene.xml": b"<s/>",
        a + "objects/assets/xyz_base.xml": b"<x/>",
        a + "objects/meshes/xyz_base/l0.stl": b"stl",
        a + "textures/wood2.png": b"png",
        a + "sawyer_xyz/sawyer_a.xml": b"<a/>",
        "pkg-1.0.dist-info/METADATA": b"Name: pkg",
    }
    drop = {
        a + "objects/meshes/other/x.stl": b"stl",
        a + "textures/other.png": b"png",
        a + "sawyer_xyz/sub/b.xml": b"<b/>",
        a + "objects/assets/other.xml": b"<o/>",
    }
    w = _wheel(tmp_path / "metaworld.whl", {**keep, **drop})
    slim.repack(w, slim.keep_metaworld, {})
    assert _record_ok(w) == set(keep)

    utils = b"import glob\nimport os\n\n\nregister(force=False)\n"
    h = {
        "hdf5plugin/__init__.py": b"",
        "hdf5plugin/_utils.py": utils,
        "hdf5plugin/plugins/libh5lz4.so": b"so",
        "hdf5plugin/plugins/libh5blosc.so": b"so",
        "hdf5plugin/plugins/libh5blosc2.so": b"so",
        "hdf5plugin/test.py": b"",
    }
    w = _wheel(tmp_path / "hdf5plugin.whl", h)
    slim.repack(w, slim.keep_hdf5plugin, {"hdf5plugin/_utils.py": slim._patch_register})
    assert _record_ok(w) == {
        "hdf5plugin/__init__.py",
        "hdf5plugin/_utils.py",
        "hdf5plugin/plugins/libh5lz4.so",
    }
    with zipfile.ZipFile(w) as z:
        patched = z.read("hdf5plugin/_utils.py").decode()
    assert "register(force=False)" not in patched and "glob.glob" in patched


def test_the_slim_metaworld_keeps_every_file_the_tabletop_scene_includes():
    if importlib.util.find_spec("metaworld") is None:
        pytest.skip("metaworld is not installed")
    slim = _module("gpu_bundle_slim")
    from jepax.envs.tabletop.scene import metaworld_assets_dir, scene_xml

    root = metaworld_assets_dir()
    meshdir = root / "sawyer_xyz"  # the scene's meshdir and texturedir
    includes = [Path(p) for p in re.findall(r'<include file="([^"]+)"', scene_xml(()))]
    files = set(includes)
    for inc in includes:  # their meshes and textures, relative to meshdir
        text = re.sub(r"<!--.*?-->", "", inc.read_text(), flags=re.S)
        for _, f in re.findall(r"<(mesh|texture)\b[^>]*\bfile=\"([^\"]+)\"", text):
            files.add((meshdir / f).resolve())
    assert len(files) > 10
    for f in files:
        assert f.is_file(), f
        rel = f.resolve().relative_to(root.resolve()).as_posix()
        assert slim.keep_metaworld(f"metaworld/assets/{rel}"), rel
    assert slim.keep_metaworld("metaworld/assets/sawyer_xyz/sawyer_basketball.xml")


DRY = ROOT / ".gpu_dry"
STEP_FILES = [
    "collect.json",
    "env.json",
    "planning.json",
    "summary.json",
    "train_step_profile.json",
    "train_throughput.json",
    "window_loading.json",
]
SCRIPTS = ["benchmarks/gpu_check.sh", "benchmarks/gpu_bundle.sh", "scripts/gpu_dry_run.sh"]


@pytest.mark.parametrize("script", SCRIPTS)
def test_the_gpu_scripts_parse(script):
    proc = subprocess.run(["bash", "-n", str(ROOT / script)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def _tiny_wheel(folder: Path) -> Path:
    """A pure-Python wheel of one empty module: a bundle that installs in a second."""
    files = {
        "gpucheck_probe/__init__.py": b"",
        "gpucheck_probe-0.1.dist-info/METADATA": b"Metadata-Version: 2.1\nName: gpucheck-probe\n"
        b"Version: 0.1\n",
        "gpucheck_probe-0.1.dist-info/WHEEL": b"Wheel-Version: 1.0\nGenerator: test\n"
        b"Root-Is-Purelib: true\nTag: py3-none-any\n",
    }
    wheel = folder / "gpucheck_probe-0.1-py3-none-any.whl"
    slim = _module("gpu_bundle_slim")
    with zipfile.ZipFile(wheel, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
        record = [slim._record_line(n, d) for n, d in files.items()]
        z.writestr(
            "gpucheck_probe-0.1.dist-info/RECORD",
            "\n".join([*record, "gpucheck_probe-0.1.dist-info/RECORD,,"]),
        )
    return wheel


@pytest.mark.parametrize("device", ["cpu", "cuda"])
def test_a_spent_budget_skips_every_step_yet_writes_the_eight_files(tmp_path, device):
    """The script's plumbing in seconds, with the CPU's and the GPU's settings: with no time
    left every step is skipped, and still each step's JSON (rc, cut), the log and the summary
    ("not measured" throughout) come out, and nothing else."""
    bundle = tmp_path / "bundle"
    bundle.mkdir()
    _tiny_wheel(bundle)
    out, work = tmp_path / "out", tmp_path / "work"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(
        DEVICE=device, PY=sys.executable, BUNDLE=str(bundle), OUT=str(out), WORK=str(work),
        BUDGET="1",
    )  # fmt: skip
    proc = subprocess.run(
        ["bash", str(BENCH / "gpu_check.sh")], env=env, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    assert sorted(p.name for p in out.iterdir()) == sorted([*STEP_FILES, "gpu_check.log"])
    assert (work / "site" / "gpucheck_probe").is_dir()  # the bundle went into the run's folder
    docs = {n: json.loads((out / n).read_text()) for n in STEP_FILES}
    assert docs["env.json"] == {"env": None, "rc": 124, "seconds": 0}
    assert docs["collect.json"]["lz4"] == {"rc": 124, "seconds": 0, "cut": True, "result": None}
    assert docs["planning.json"]["plan_latency"]["cut"] is True
    arms = ["visual"] if device == "cpu" else ["visual", "jepax"]
    assert set(docs["train_throughput.json"]) == {"compile_off", *(f"compile_on/{a}" for a in arms)}
    assert all(s["result"] is None for s in docs["train_throughput.json"].values())
    values = {r["measurement"]: r["value"] for r in docs["summary.json"]["rows"]}
    assert values["jepax Visual step / swm LeWM step (compile off)"] == "not measured"
    assert values["cem plan, median"] == "not measured"
    assert values["collect lz4"] == "not measured"
    assert docs["summary.json"]["command"].endswith("BUDGET='1' bash benchmarks/gpu_check.sh")
    log = (out / "gpu_check.log").read_text()
    assert "plan_latency skipped" in log and log.rstrip().splitlines()[-1].startswith("  steps:")
    assert log.index("== done") < log.index("== GPU check summary")


@pytest.mark.slow
def test_the_gpu_check_dry_run_writes_every_step_json(tmp_path):
    py = Path(os.environ.get("GPU_DRY_PY", DRY / "bare" / "bin" / "python"))
    bundle = Path(os.environ.get("GPU_DRY_BUNDLE", DRY / "bundle"))
    if not py.exists() or not list(bundle.glob("*.whl")):
        pytest.skip(
            f"no bare Python at {py} or no bundle in {bundle}: `bash scripts/gpu_dry_run.sh` "
            "builds both (GPU_DRY_PY / GPU_DRY_BUNDLE name others)"
        )
    out = tmp_path / "out"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(DEVICE="cpu", PY=str(py), BUNDLE=str(bundle), OUT=str(out), OMP_NUM_THREADS="1")
    proc = subprocess.run(
        ["bash", str(BENCH / "gpu_check.sh")],
        env=env,
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    assert sorted(p.name for p in out.iterdir()) == sorted([*STEP_FILES, "gpu_check.log"])
    docs = {n: json.loads((out / n).read_text()) for n in STEP_FILES}
    assert set(docs["env.json"]["imports"].values()) == {"ok"}
    assert docs["env.json"]["render"] == "ok"
    assert docs["env.json"]["cuda_available"] is False
    assert docs["env.json"]["source"]["commit"] and docs["env.json"]["date"]
    for name in set(STEP_FILES) - {"env.json", "summary.json"}:
        for key, step in docs[name].items():
            assert step["rc"] == 0 and step["result"] is not None, (name, key, step)
            if isinstance(step["result"], dict) and "complete" in step["result"]:
                assert step["result"]["complete"] is True, (name, key)
    assert set(docs["train_throughput.json"]) == {"compile_off", "compile_on/visual"}
    rows = docs["train_throughput.json"]["compile_off"]["result"]["rows"]
    assert {"visual/memory", "visual/loader", "jepax/memory", "jepax/loader"} <= set(rows)
    assert rows["swm_visual"].get("ratio_vs_swm", 0) > 0, rows["swm_visual"]
    assert set(docs["collect.json"]) == {"lz4", "gzip"} == set(docs["window_loading.json"])
    summary = {r["measurement"]: r["value"] for r in docs["summary.json"]["rows"]}
    assert summary["jepax Visual step / swm LeWM step (compile off)"] != "not measured"
    assert summary["batched / sequential control (batch 2)"] != "not measured"
    assert "GPU check summary" in proc.stdout
