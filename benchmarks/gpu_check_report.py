"""The JSON files and the closing table of `benchmarks/gpu_check.sh`.

    python benchmarks/gpu_check_report.py env OUT/env.json
    python benchmarks/gpu_check_report.py record OUT/x.json KEY RC SECONDS [RESULT]
    python benchmarks/gpu_check_report.py summary OUT

``record`` adds ``KEY: {rc, seconds, cut, result}`` to ``x.json`` (created if absent, rewritten
atomically), where ``result`` is RESULT read as JSON, as JSON lines (``.jsonl``: a list), or,
for a corpus directory, its size and counts; ``null`` when RESULT is missing (a failed or cut
step). ``summary`` reads the step files of OUT, writes ``OUT/summary.json`` and prints one row
per measurement with its aim, "not measured" where a step did not deliver it.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

CUT = (124, 137)
"""Exit statuses of a step stopped by its own ``timeout``."""


def write_json(path: Path, doc) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1, default=str))
    os.replace(tmp, path)


def read_result(src: str | None):
    if not src:
        return None
    p = Path(src)
    if p.is_dir():
        return corpus_stats(p)
    if not p.is_file() or p.stat().st_size == 0:
        return None
    text = p.read_text()
    try:
        if p.suffix == ".jsonl":
            return [json.loads(line) for line in text.splitlines() if line.strip().startswith("{")]
        return json.loads(text)
    except json.JSONDecodeError as e:
        return {"unreadable": f"{p.name}: {e}"}


def corpus_stats(root: Path) -> dict | None:
    """Frames, rows and bytes of a corpus directory (None without a manifest)."""
    manifest = root / "manifest.json"
    if not manifest.is_file():
        return None
    m = json.loads(manifest.read_text())
    counts = m.get("counts", {})
    shards = sorted((root / "shards").glob("*.h5"))
    nbytes = sum(f.stat().st_size for f in shards)
    rows = int(counts.get("rows", 0))
    return {
        "image_size": m.get("image_size"),
        "episodes": counts.get("episodes"),
        "rows": rows,
        "per_split": counts.get("per_split"),
        "shards": len(shards),
        "shard_bytes": nbytes,
        "bytes_per_row": round(nbytes / rows) if rows else None,
    }


def record(path: str, key: str, rc: str, seconds: str, src: str | None = None) -> None:
    p = Path(path)
    doc = json.loads(p.read_text()) if p.is_file() else {}
    doc[key] = {
        "rc": int(rc),
        "seconds": int(seconds),
        "cut": int(rc) in CUT,
        "result": read_result(src),
    }
    write_json(p, doc)


def source(root: Path, bundle: Path | None) -> dict:
    """The commit the check runs: ``git`` in ``root`` where the checkout has its ``.git``, else
    what ``benchmarks/gpu_bundle.sh`` recorded next to the wheels (``SOURCE.json``)."""
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True
        )
        if head.returncode == 0:
            status = subprocess.run(
                ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                capture_output=True,
                text=True,
            )
            dirty = len(status.stdout.splitlines()) if status.returncode == 0 else None
            return {"commit": head.stdout.strip(), "modified_files": dirty, "from": "git"}
    except OSError:  # no git on the machine
        pass
    rec = bundle / "SOURCE.json" if bundle else None
    if rec and rec.is_file():
        doc = json.loads(rec.read_text())
        return {**doc, "from": f"{rec.name} of the bundle"}
    return {"commit": None, "from": "unknown (no .git, no bundle record)"}


def machine() -> dict:
    """Host, CPU, memory and GPU of this machine, as far as it tells."""
    doc: dict = {"host": platform.node(), "platform": platform.platform(), "cpus": os.cpu_count()}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                doc["cpu"] = line.split(":", 1)[1].strip()
                break
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                doc["mem_gib"] = round(int(line.split()[1]) / 2**20, 1)
                break
    except OSError:
        pass
    try:
        q = "name,memory.total,driver_version"
        smi = subprocess.run(
            ["nvidia-smi", f"--query-gpu={q}", "--format=csv,noheader"],
            capture_output=True,
            text=True,
            timeout=20,
        )
        if smi.returncode == 0 and smi.stdout.strip():
            doc["nvidia_smi"] = smi.stdout.strip().splitlines()
    except (OSError, subprocess.TimeoutExpired):
        pass
    return doc


def render_check() -> str:
    """ "ok" when MuJoCo renders a 32-px frame with this ``MUJOCO_GL``, else the error."""
    try:
        import mujoco

        xml = "<mujoco><worldbody><light/><geom type='sphere' size='.1'/></worldbody></mujoco>"
        model = mujoco.MjModel.from_xml_string(xml)
        data = mujoco.MjData(model)
        with mujoco.Renderer(model, 32, 32) as r:
            mujoco.mj_forward(model, data)
            r.update_scene(data)
            frame = r.render()
        return "ok" if frame.shape == (32, 32, 3) else f"frame of shape {frame.shape}"
    except Exception as e:  # noqa: BLE001 -- reported: collection needs it, the rest does not
        return f"{type(e).__name__}: {e}"


def env(path: str) -> None:
    """Date, commit, command and machine, then the interpreter, torch, device and the versions
    of what the check imports; exits 1 when an import the check needs fails."""
    from importlib import metadata

    import torch

    root = Path(__file__).resolve().parents[1]
    bundle = os.environ.get("GPU_CHECK_BUNDLE")
    doc: dict = {
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "source": source(root, Path(bundle) if bundle else None),
        "command": os.environ.get("GPU_CHECK_COMMAND"),
        "machine": machine(),
        "python": sys.version.split()[0],
        "executable": sys.executable,
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "cuda_available": torch.cuda.is_available(),
    }
    if torch.cuda.is_available():
        props = torch.cuda.get_device_properties(0)
        doc |= {
            "gpu": props.name,
            "gpu_mem_gib": round(props.total_memory / 2**30, 1),
            "bf16": torch.cuda.is_bf16_supported(),
        }
    versions = {}
    for name in (
        "mujoco", "metaworld", "hdf5plugin", "h5py", "gymnasium", "hydra-core", "omegaconf",
        "stable-worldmodel", "loguru", "fast-simplification", "PyOpenGL", "lightning",
        "transformers", "numpy", "einops",
    ):  # fmt: skip
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    doc["versions"] = versions
    imports = {}
    for mod in ("jepax.cli", "jepax.envs.tabletop.env", "jepax.data.windows", "hdf5plugin"):
        try:
            __import__(mod)
            imports[mod] = "ok"
        except Exception as e:  # noqa: BLE001 -- reported, not raised: the env step records it
            imports[mod] = f"{type(e).__name__}: {e}"
    doc["imports"] = imports
    doc["render"] = render_check()
    keys = (
        "MUJOCO_GL", "PYTHONPATH", "JEPAX_CACHE", "OMP_NUM_THREADS", "CUDA_VISIBLE_DEVICES",
        "__EGL_VENDOR_LIBRARY_FILENAMES",
    )  # fmt: skip
    doc["env"] = {k: os.environ.get(k) for k in keys}
    write_json(Path(path), doc)
    print(json.dumps(doc, indent=1))
    if any(v != "ok" for v in imports.values()):
        sys.exit(1)


def _load(out: Path, name: str) -> dict:
    p = out / name
    return json.loads(p.read_text()) if p.is_file() else {}


def _res(doc: dict, key: str):
    return (doc.get(key) or {}).get("result")


def _fmt(v, spec: str = ".3g", unit: str = "") -> str:
    if v is None:
        return "not measured"
    return f"{v:{spec}}{unit}"


def summary(out_dir: str) -> None:
    out = Path(out_dir)
    env_ = _load(out, "env.json")
    collect = _load(out, "collect.json")
    loading = _load(out, "window_loading.json")
    train = _load(out, "train_throughput.json")
    planning = _load(out, "planning.json")
    profile = _load(out, "train_step_profile.json")

    rows: list[dict] = []

    def add(measurement: str, value: str, aim: str = "", met: bool | None = None) -> None:
        verdict = "" if met is None else ("met" if met else "NOT met")
        rows.append({"measurement": measurement, "value": value, "aim": aim, "verdict": verdict})

    t_off = (_res(train, "compile_off") or {}).get("rows", {})
    t_on: dict = {}  # compile on: one run an arm ("compile_on/<arm>")
    for key in sorted(k for k in train if k.startswith("compile_on")):
        t_on.update((_res(train, key) or {}).get("rows", {}))
    both = {**t_off, **t_on}
    meta = _res(train, "compile_off") or next(
        (_res(train, k) for k in train if k.startswith("compile_on") and _res(train, k)), {}
    )
    tag = ""
    if meta:
        tag = f" ({meta.get('preset')} b{meta.get('batch')} {meta.get('image_size')}px)"
    for arm in ("visual", "jepax"):
        for c in ("", "/compiled"):
            for where in ("memory", "loader"):
                r = both.get(f"{arm}/{where}{c}")
                v = None if not r else r.get("windows_per_s")
                if r and where == "loader":
                    note = f"efficiency {r.get('efficiency', 0):.2f} (aim >= 0.9)"
                    if r.get("peak_gib") is not None:
                        note += f", peak {r['peak_gib']:.1f} GiB"
                    add(f"train {arm}/{where}{c} windows/s{tag}", _fmt(v, ".1f"), note,
                        r.get("efficiency", 0) >= 0.9)  # fmt: skip
                else:
                    add(f"train {arm}/{where}{c} windows/s{tag}", _fmt(v, ".1f"))
    swm = t_off.get("swm_visual") or {}
    ratio = swm.get("ratio_vs_swm")
    ratio_c = None
    if swm.get("s_per_step") and t_on.get("visual/memory/compiled"):
        ratio_c = t_on["visual/memory/compiled"]["s_per_step"] / swm["s_per_step"]
    for label, r in (("compile off", ratio), ("compiled", ratio_c)):
        add(f"jepax Visual step / swm LeWM step ({label})", _fmt(r, ".2f"), "<= 0.5",
            None if r is None else r <= 0.5)  # fmt: skip
    if "skipped" in swm:
        add("swm LeWM step", "skipped", swm["skipped"])

    lat = _res(planning, "plan_latency")
    lat = lat if isinstance(lat, list) else []
    for r in lat:
        cem = r["planner"] == "cem"
        add(f"{r['planner']} plan {r['samples']}x{r['iterations']} ({r['model']}), median",
            _fmt(r.get("median_s"), ".3f", " s"), "< 0.5 s" if cem else "",
            r["median_s"] < 0.5 if cem else None)  # fmt: skip
    if not lat:
        add("cem plan, median", "not measured", "< 0.5 s")
    cb = _res(planning, "control_batch") or {}
    x = cb.get("ratio_batched_vs_sequential")
    add(f"batched / sequential control (batch {cb.get('batch', '?')})", _fmt(x, ".2f", "x"),
        ">= 4x", None if x is None else x >= 4)  # fmt: skip

    # the fastest compute-bound rate (memory rows, compiled or not) is what a loader must feed
    demand = max((r["windows_per_s"] for k, r in both.items() if "/memory" in k), default=0)
    for codec in ("lz4", "gzip"):
        res = (_res(loading, codec) or {}).get("rows", {})
        ws = [(int(k.rsplit("_w", 1)[1]), k) for k in res if k.startswith(("loader_w", "seg"))]
        top = max((w for w, _ in ws), default=None)
        for _, k in sorted(x for x in ws if x[0] == top):
            v = res[k]["windows_per_s"]
            if demand:
                add(f"loader {codec} {k} windows/s", _fmt(v, ".0f"),
                    f">= step demand {demand:.0f} windows/s", v >= demand)  # fmt: skip
            else:
                add(f"loader {codec} {k} windows/s", _fmt(v, ".0f"), "step demand not measured")
        if not ws:
            add(f"loader {codec} windows/s", "not measured")
    for codec in ("lz4", "gzip"):
        c = collect.get(codec) or {}
        r = c.get("result") or {}
        v = None
        if r:
            v = f"{r['episodes']} ep, {r['shard_bytes'] / 2**20:.1f} MiB in {c['seconds']} s"
        add(f"collect {codec}", v or "not measured")
    for arm, r in ((_res(profile, "profile") or {}).get("rows") or {}).items():
        biggest = sorted(r.get("fractions", {}).items(), key=lambda x: -x[1])[:3]
        add(f"profile {arm}", ", ".join(f"{g} {100 * v:.0f}%" for g, v in biggest),
            f"math-only attention / default {r['math_over_default']:.2f}")  # fmt: skip

    steps = {}
    for name, doc in (
        ("collect", collect),
        ("window_loading", loading),
        ("train_throughput", train),
        ("planning", planning),
        ("train_step_profile", profile),
    ):
        for key, v in doc.items():
            steps[f"{name}.{key}"] = {k: v[k] for k in ("rc", "seconds", "cut")}
    # from env.json; where its step did not run, from here (the summary runs in the same place)
    bundle = os.environ.get("GPU_CHECK_BUNDLE")
    src = env_.get("source") or source(Path(__file__).resolve().parents[1], bundle and Path(bundle))
    mach = env_.get("machine") or machine()
    doc = {
        "date": env_.get("date") or datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "commit": src.get("commit"),
        "modified_files": src.get("modified_files"),
        "command": env_.get("command") or os.environ.get("GPU_CHECK_COMMAND"),
        "machine": mach,
        "device": env_.get("gpu") or ("cpu" if env_.get("cuda_available") is False else None),
        "torch": env_.get("torch"),
        "rows": rows,
        "steps": steps,
    }
    write_json(out / "summary.json", doc)
    w = max(len(r["measurement"]) for r in rows)
    commit = (src.get("commit") or "unknown")[:12]
    if src.get("modified_files"):
        commit += f" + {src['modified_files']} modified files"
    print(f"\n== GPU check summary ({doc['device']}, torch {doc['torch']})")
    print(
        f"  date {doc['date']}, commit {commit}, host {mach.get('host')}, {mach.get('cpus')} CPUs"
    )
    print(f"  command: {doc['command']}")
    for r in rows:
        line = f"  {r['measurement']:<{w}}  {r['value']:>22}  {r['aim']}"
        print(f"{line}  [{r['verdict']}]" if r["verdict"] else line)
    print("  steps: " + ", ".join(
        f"{k} rc={s['rc']}{' (cut)' if s['cut'] else ''} {s['seconds']}s" for k, s in steps.items()
    ))  # fmt: skip


def main() -> None:
    cmd, *args = sys.argv[1:] or ["-h"]
    if cmd == "env" and len(args) == 1:
        env(*args)
    elif cmd == "record" and len(args) in (4, 5):
        record(*args)
    elif cmd == "summary" and len(args) == 1:
        summary(*args)
    else:
        raise SystemExit(__doc__)


if __name__ == "__main__":
    main()
