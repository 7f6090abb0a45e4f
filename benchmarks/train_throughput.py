"""Training throughput (windows/s): compute-bound, end to end through the loader, and vs swm.

Usage:
    python benchmarks/train_throughput.py --preset tiny --corpus runs/demo-tworoom/corpus
    python benchmarks/train_throughput.py --preset paper --corpus /data/c224 --workers 16 \\
        --compile both                        # a GPU: compile off and on
    python benchmarks/train_throughput.py --preset tiny --corpus runs/demo-tworoom/corpus \\
        --window-run 1 4 8                    # also the rows of runs of 4 and of 8 windows
    python benchmarks/train_throughput.py --smoke  # makes a smoke corpus in a temp dir

Rows, per arm (``--arms``, default visual and jepax), every one a full optimizer step
(forward, backward, gradient clipping, AdamW; bf16 autocast on GPUs, fused AdamW on CUDA,
as ``jepax train`` runs them):

    <arm>/memory[/compiled]   one batch of real windows kept on the device, reused every step:
                              the compute-bound rate.
    <arm>/loader[/compiled]   batches drawn from ``WindowDataset`` through the DataLoader
                              ``jepax train`` builds (``--workers``, pinned memory, persistent
                              workers), copied to the device every step: end to end.
    efficiency                loader / memory windows/s of the same arm: the part of the
                              compute-bound rate the input side delivers (target >= 0.9).
    swm_visual                stable-worldmodel 0.1.1's own ``LeWM`` (loaded by swm's
                              ``load_pretrained`` from the visual model exported in swm's layout,
                              so the same sizes and weights) trained with swm's ``SIGReg`` on
                              the memory batch (pixels pre-normalised, as swm's loader hands them
                              over); ``ratio_vs_swm`` = jepax visual step time / swm step time.
                              Skipped with a line when stable-worldmodel is absent.

``--window-run k ...`` (default 1) measures the arm rows at each ``train.window_run`` = k; the
k > 1 rows are named ``<arm>/memory/k<k>[/compiled]`` and ``<arm>/loader/k<k>[/compiled]`` (k = 1
keeps the names above). Their batches are in the run layout that training draws at k > 1
(``jepax.data.runs``): ``RunPlan`` over the corpus's training windows, batch_size / k runs of k
consecutive windows of one episode, so still batch_size windows a step, each distinct frame
carried and encoded once (``frames`` + ``frame_index``, ``VisualWorldModel.encode_gathered``).
The memory row steps on the plan's first batch; the loader row draws the plan's batches through
``RunBatches`` and ``RunBatchSampler`` as ``jepax train`` does (an epoch after another). Every
arm row records ``window_run`` and, for the memory rows, ``frames_per_window`` (the frames the
ViT encodes per window: T at k = 1, about (k + T - 1) / k at k > 1; a run split by a batch
boundary adds T - 1). Only the visual encoder's work changes with k: the jepax arm's physical
branch encodes every window's object tokens whatever k. Ratios, all of step times (lower is
faster; every row steps on batch_size windows, so they are also ratios per window):
``ratio_vs_k1`` = the row's step time / that of the k = 1 row of the same arm, kind and compile
setting (when k = 1 is measured); on every memory row, ``ratio_vs_swm`` = its step time / swm's
LeWM step time (swm trains on windows, each frame encoded in every window that holds it; its
model has no physical branch, which the jepax arm's time includes).

Steps run after ``--warmup`` untimed ones (compilation happens there); each row reports the
median step time, and the memory and swm rows their roofline figures (`benchmarks/roofline.py`:
the step's counted FLOPs, the FLOP/s achieved, and their fraction of the machine's measured peak,
a large fp32 matmul on a CPU or bf16 on a GPU, on the same threads in the same run). The
machine is shared: read the ratios, not the absolute numbers. Writes JSON (``--out``) after every
row, with ``complete`` false until the last.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import itertools
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from torch.utils.data import DataLoader, RandomSampler

from jepax.data.runs import RunPlan, passes, run_batch, run_loader
from jepax.data.windows import WindowDataset
from jepax.objectives import TrainingSystem, combine, compute_terms, loss_weights
from jepax.train import compiled_modules, compose_config, optimizer_kernel

sys.path.insert(0, str(Path(__file__).resolve().parent))
from roofline import count_flops, describe, measured_peak, roofline  # noqa: E402


def bf16_autocast(device: torch.device) -> bool:
    """Whether a step on ``device`` runs under bf16 autocast (as ``jepax train``'s precision
    ``auto``): CUDA devices that support bf16."""
    return device.type == "cuda" and torch.cuda.is_bf16_supported()


def autocast(device: torch.device, bf16: bool):
    """bf16 autocast on ``device`` where ``bf16``, else nothing (so a step also runs on devices
    that have no autocast, as the meta device of the tests)."""
    if bf16:
        return torch.autocast(device_type=device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


class Stepper:
    """One arm's training system, optimizer and step, as ``jepax train`` runs them."""

    def __init__(
        self, cfg, arm: str, device: torch.device, compile_: bool, bf16: bool | None = None
    ) -> None:
        loss_cfg = OmegaConf.to_object(cfg.train.loss)
        torch.manual_seed(0)
        self.system = TrainingSystem(cfg.model, loss_cfg, arm).train().to(device)
        if compile_:
            for m in compiled_modules(self.system):
                m.compile()
        self.weights = loss_weights(arm, loss_cfg)
        o = cfg.train.optim
        self.opt = torch.optim.AdamW(
            self.system.parameters(),
            lr=o.lr,
            weight_decay=o.weight_decay,
            **{optimizer_kernel("auto", device): True},
        )
        self.clip = cfg.train.grad_clip
        self.device = device
        self.bf16 = bf16_autocast(device) if bf16 is None else bf16

    def __call__(self, batch: dict) -> None:
        with autocast(self.device, self.bf16):
            loss = combine(compute_terms(self.system, batch), self.weights, check_finite=False)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.system.parameters(), self.clip)
        self.opt.step()


def timed(step, batches, steps: int, warmup: int, device: torch.device) -> float:
    """Median seconds per step of ``step(next(batches))`` over ``steps`` after ``warmup``."""
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    times = []
    for i in range(warmup + steps):
        t0 = time.perf_counter()
        step(next(batches))
        sync(device)
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def to_device(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def memory_batch(preset: str, batch: int | None, corpus: str, device: torch.device):
    """(training config of ``preset`` [with ``batch``], the corpus's training windows, one
    batch of them on ``device``): what every row steps on. Exits when the corpus's frames are
    not the preset's size."""
    cfg = compose_config(preset, [f"train.batch_size={batch}"] if batch else [])
    ds = WindowDataset(corpus, "train", history=cfg.model.history)
    # The corpus fixes the action encoder's input width, as in `jepax train`.
    cfg.model.action_dim = ds.manifest.get("action", {}).get("chunk_dim", cfg.model.action_dim)
    frame, size = ds[0]["pixels"].shape[-2], cfg.model.vision.image_size
    if frame != size:
        sys.exit(f"--corpus has {frame}-px frames; preset {preset} trains on {size} px")
    loader = DataLoader(ds, batch_size=cfg.train.batch_size, shuffle=True, drop_last=True)
    return cfg, ds, to_device(next(iter(loader)), device)


def loader_batches(ds: WindowDataset, batch: int, workers: int, device: torch.device):
    """Endless device batches through the DataLoader ``jepax train`` builds."""
    loader = DataLoader(
        ds,
        batch_size=batch,
        sampler=RandomSampler(ds, replacement=True, generator=torch.Generator().manual_seed(0)),
        drop_last=True,
        num_workers=workers,
        persistent_workers=workers > 0,
        pin_memory=device.type == "cuda",
    )
    while True:  # an endless stream: the sampler draws with replacement
        for cpu_batch in loader:
            yield to_device(cpu_batch, device)


def run_plan(ds: WindowDataset, batch: int, k: int) -> RunPlan:
    """The run plan of ``train.window_run`` = ``k`` over ``ds`` (seed 0): batches of ``batch``
    windows, ``batch / k`` runs of k. Exits when ``batch`` is not a multiple of k or the
    windows make no batch."""
    if batch % k:
        sys.exit(f"--window-run {k}: the batch, {batch}, must be a multiple of k")
    plan = RunPlan(ds.index, batch, k, seed=0)
    if plan.num_batches < 1:
        sys.exit(f"--window-run {k}: {plan.num_windows} windows, fewer than a batch of {batch}")
    return plan


def run_loader_batches(ds: WindowDataset, plan: RunPlan, workers: int, device: torch.device):
    """Endless device batches in the run layout through the loader ``jepax train`` builds at
    ``train.window_run`` > 1 (``RunBatches`` in ``RunBatchSampler``'s order), epoch after
    epoch."""
    loader = run_loader(ds, plan, seed=0, num_workers=workers, pin_memory=device.type == "cuda")
    for cpu_batch in passes(loader):
        yield to_device(cpu_batch, device)


def swm_stepper(cfg, device: torch.device, bf16: bool | None = None):
    """swm 0.1.1's LeWM and SIGReg at the preset's sizes, or (None, reason); bf16 autocast as
    ``bf16`` says (default: as ``jepax train`` on ``device``)."""
    try:
        from jepax.envs.lewm.swm import SWMUnavailable, load_swm_models
        from jepax.models.lewm_interop import export_lewm
        from jepax.models.world_model import VisualWorldModel

        load_pretrained, _ = load_swm_models()
        from loguru import logger
        from stable_worldmodel.wm.loss import SIGReg as SwmSIGReg

        logger.disable("stable_worldmodel")  # its "Loading checkpoint from folder" line
    except (ImportError, SWMUnavailable) as e:
        return None, f"stable-worldmodel not usable ({e})"
    torch.manual_seed(0)
    ours = VisualWorldModel(cfg.model)
    with tempfile.TemporaryDirectory() as d, contextlib.redirect_stdout(io.StringIO()):
        export_lewm(ours, Path(d) / "m")
        model = load_pretrained(str(Path(d) / "m")).to(device).train()
    sigreg = SwmSIGReg(cfg.train.loss.sigreg_knots, cfg.train.loss.sigreg_num_proj).to(device)
    lam = cfg.train.loss.beta
    H = cfg.model.history
    opt = torch.optim.AdamW(
        model.parameters(),
        lr=cfg.train.optim.lr,
        weight_decay=cfg.train.optim.weight_decay,
        **{optimizer_kernel("auto", device): True},
    )
    bf16 = bf16_autocast(device) if bf16 is None else bf16

    def step(info: dict) -> None:
        with autocast(device, bf16):
            info = model.encode(dict(info))
            emb, act = info["emb"], info["act_emb"]
            pred = model.predict(emb[:, :H], act[:, :H])
            loss = (pred - emb[:, 1:]).square().mean() + lam * sigreg(emb.transpose(0, 1))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.train.grad_clip)
        opt.step()

    return step, None


def swm_batch(batch: dict, cfg) -> dict:
    """The memory batch as swm's training loop receives it: float pixels (B, T, C, H, W)
    normalised with ImageNet statistics, actions (B, H, A)."""
    px = batch["pixels"].permute(0, 1, 4, 2, 3).float().div(255.0)
    mean = torch.tensor([0.485, 0.456, 0.406], device=px.device).view(1, 1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225], device=px.device).view(1, 1, 3, 1, 1)
    return {"pixels": (px - mean) / std, "action": batch["action"]}


def smoke_corpus(root: Path) -> Path:
    """``jepax collect preset=smoke`` into ``root/corpus`` (~15 s)."""
    from jepax.cli import main

    out = root / "corpus"
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        main(["collect", "preset=smoke", f"out={out}"])
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="tiny")
    p.add_argument("--corpus", default=None, help="corpus at the preset's image size")
    p.add_argument("--arms", nargs="*", default=["visual", "jepax"])
    p.add_argument("--batch", type=int, default=None, help="override the preset's batch")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--threads", type=int, default=torch.get_num_threads())
    p.add_argument("--compile", choices=["off", "on", "both"], default="off")
    p.add_argument(
        "--window-run",
        type=int,
        nargs="+",
        default=[1],
        metavar="K",
        help="train.window_run values to measure (runs of K consecutive windows; default 1)",
    )
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--no-swm", action="store_true", help="skip the swm_visual row")
    p.add_argument("--out", default="train_throughput.json")
    p.add_argument("--smoke", action="store_true", help="smoke preset and corpus, 2 steps")
    args = p.parse_args()
    tmp = tempfile.TemporaryDirectory()
    if args.smoke:  # smoke preset; a new smoke corpus unless --corpus names one
        args.preset, args.steps, args.warmup, args.workers = "smoke", 2, 1, 0
        args.corpus = args.corpus or str(smoke_corpus(Path(tmp.name)))
    if args.corpus is None:
        sys.exit("--corpus is required (a corpus at the preset's image size), or --smoke")
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    cfg, ds, memory = memory_batch(args.preset, args.batch, args.corpus, device)
    B, S = cfg.train.batch_size, cfg.model.vision.image_size
    compiles = {"off": [False], "on": [True], "both": [False, True]}[args.compile]
    ks = sorted(set(args.window_run))  # k = 1 first: the rows the others are compared with
    if ks[0] < 1:
        sys.exit(f"--window-run: every k must be >= 1, got {ks[0]}")
    plans = {k: run_plan(ds, B, k) for k in ks if k > 1}
    batches = {1: memory} | {
        k: to_device(run_batch(ds, plan.batch_runs(0, 0)), device) for k, plan in plans.items()
    }
    T = memory["pixels"].shape[1]

    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    meta = {
        "preset": args.preset,
        "batch": B,
        "image_size": S,
        "device": name,
        "threads": args.threads,
        "workers": args.workers,
        "window_run": ks,
        "window_frames": T,
        "torch": torch.__version__,
    }
    peak = measured_peak(device)  # the machine's matmul rate, same threads, this run
    meta["peak"] = peak
    rows: dict[str, dict] = {}
    flops: dict[tuple[str, int], int] = {}

    def arm_flops(arm: str, k: int) -> int:
        """One eager step's counted FLOPs at window_run ``k`` (the compiled step does the same
        work)."""
        if (arm, k) not in flops:
            flops[arm, k] = count_flops(lambda: Stepper(cfg, arm, device, False)(batches[k]))
        return flops[arm, k]

    def row_name(arm: str, where: str, k: int, tag: str) -> str:
        return f"{arm}/{where}{f'/k{k}' if k > 1 else ''}{tag}"

    def save(complete: bool) -> None:
        """The JSON so far (``complete`` false until the last row): a run stopped by a time
        limit keeps the rows it measured."""
        tmp = Path(args.out + ".tmp")
        tmp.write_text(json.dumps({**meta, "complete": complete, "rows": rows}, indent=2))
        tmp.replace(args.out)

    for arm, comp, k in itertools.product(args.arms, compiles, ks):
        tag = "/compiled" if comp else ""
        step = Stepper(cfg, arm, device, comp)
        batch = batches[k]
        t_mem = timed(step, itertools.repeat(batch), args.steps, args.warmup, device)
        frames = len(batch["frames"]) if k > 1 else B * T
        mem = rows[row_name(arm, "memory", k, tag)] = {
            "window_run": k,
            "s_per_step": t_mem,
            "windows_per_s": B / t_mem,
            "frames_per_window": frames / B,
            **roofline(arm_flops(arm, k), t_mem, peak),
        }
        save(False)
        stream = (
            run_loader_batches(ds, plans[k], args.workers, device)
            if k > 1
            else loader_batches(ds, B, args.workers, device)
        )
        t_load = timed(step, stream, args.steps, args.warmup, device)
        load = rows[row_name(arm, "loader", k, tag)] = {
            "window_run": k,
            "s_per_step": t_load,
            "windows_per_s": B / t_load,
            "efficiency": t_mem / t_load,
        }
        if device.type == "cuda":  # peak of the loader row (same model, same batch size)
            load["peak_gib"] = torch.cuda.max_memory_allocated() / 2**30
        for row, where in ((mem, "memory"), (load, "loader")):
            base = rows.get(row_name(arm, where, 1, tag))
            if base is not None:
                row["ratio_vs_k1"] = row["s_per_step"] / base["s_per_step"]
        save(False)
    if not args.no_swm:
        swm_step, why = swm_stepper(cfg, device)
        if swm_step is None:
            rows["swm_visual"] = {"skipped": why}
        else:
            swm_input = swm_batch(memory, cfg)
            t_swm = timed(swm_step, itertools.repeat(swm_input), args.steps, args.warmup, device)
            swm = {"s_per_step": t_swm, "windows_per_s": B / t_swm}
            if "visual/memory" in rows:
                swm["ratio_vs_swm"] = rows["visual/memory"]["s_per_step"] / t_swm
            if "visual/memory/compiled" in rows:
                swm["ratio_vs_swm_compiled"] = rows["visual/memory/compiled"]["s_per_step"] / t_swm
            swm.update(roofline(count_flops(lambda: swm_step(swm_input)), t_swm, peak))
            for key, row in rows.items():  # every arm's memory rows, per window (same B)
                if "/memory" in key:
                    row["ratio_vs_swm"] = row["s_per_step"] / t_swm
            rows["swm_visual"] = swm
    save(True)

    print(
        f"preset={args.preset} batch={B} image={S}px device={name} threads={args.threads} "
        f"workers={args.workers} corpus={args.corpus} peak {peak['flops_per_s'] / 1e9:.1f} "
        f"GFLOP/s ({peak['dtype']} matmul {peak['size']}^2)"
    )
    if any(k > 1 for k in ks):
        print(
            f"  window_run k > 1: runs of k windows, {B} windows a step as at k = 1; time vs "
            "k=1 and vs swm are step-time ratios (lower is faster); the jepax arm's physical "
            "branch does the same work at every k"
        )
    for key, r in rows.items():
        if "skipped" in r:
            print(f"  {key:26s} skipped: {r['skipped']}")
            continue
        extra = ""
        if "frames_per_window" in r:
            extra += f"  {r['frames_per_window']:.2f} frames/window"
        if "efficiency" in r:
            extra += f"  efficiency {r['efficiency']:.2f}"
            if "peak_gib" in r:
                extra += f"  peak {r['peak_gib']:.1f} GiB"
        if r.get("window_run", 1) > 1 and "ratio_vs_k1" in r:
            extra += f"  time vs k=1 {r['ratio_vs_k1']:.2f}"
        if key == "swm_visual" and "ratio_vs_swm" in r:
            extra += f"  jepax/swm time {r['ratio_vs_swm']:.2f}"
            if "ratio_vs_swm_compiled" in r:
                extra += f" (compiled {r['ratio_vs_swm_compiled']:.2f})"
        elif "ratio_vs_swm" in r:
            extra += f"  vs swm {r['ratio_vs_swm']:.2f}"
        print(
            f"  {key:26s} {1e3 * r['s_per_step']:9.1f} ms/step {r['windows_per_s']:9.1f} "
            f"windows/s{extra}{describe(r)}"
        )
    tmp.cleanup()


if __name__ == "__main__":
    main()
