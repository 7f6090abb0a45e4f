"""Window loading throughput: ``WindowDataset`` vs a plain h5py reader of the same windows.

Usage:
    python benchmarks/window_loading.py --corpus runs/corpus-tiny
    python benchmarks/window_loading.py --smoke            # makes a smoke corpus in a temp dir

Rows, all over the same random sample of training-split windows (T = history + 1 rows each):

    h5py        baseline: one ``h5py.File`` per shard opened once; per window it reads the T
                frames, the ``history`` action chunks and the T rows of the privileged columns
                (obj_pos, obj_rot, ee_rot, ee_pos, ee_open) as raw arrays: no normalization,
                no token assembly, no tensors, no collation.
    getitem     ``WindowDataset.__getitem__`` in a loop (random access, one process).
    loader_w0   ``torch.utils.data.DataLoader`` (batch 64, 0 workers) over the same windows.
    loader_w2   the same with 2 workers (worker start-up included: what one pass costs).
    segments_wN ``train.loader=segments`` (``jepax.data.segments``): batches of 64 cut from
                groups of up to 8 batches of contiguous segments of 16 windows, every frame
                inflated once; N workers (a pass over the epoch's first groups, up to the same
                number of windows).

The rows run round-robin ``--repeats`` times after one untimed pass that warms the page cache,
and each row reports its median windows/s and the ratio to the h5py baseline measured in the
same run. The machine is shared: read the ratios, not the absolute numbers. Writes JSON
(``--out``) after every timed row, with ``complete`` false until the last.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import torch
from torch.utils.data import DataLoader, Subset

from jepax.data.segments import EpochPlan, GroupBatchSampler, SegmentBatches, cache_groups
from jepax.data.windows import WindowDataset

_PRIV_COLUMNS = ("obj_pos", "obj_rot", "ee_rot", "ee_pos", "ee_open")
BATCH = 64
LANES = 4  # groups interleaved by the segment loader (divisible by the worker counts used)


class PlainH5Windows:
    """The baseline: the windows of ``ds.index`` read straight from the shards with h5py.

    Args:
        ds: the ``WindowDataset`` whose windows (episode, start row) are read; only its index,
            episode table and manifest are used.
    """

    def __init__(self, ds: WindowDataset) -> None:
        self.ds = ds
        shards = ds.manifest["shards"]
        used = sorted({e["shard"] for e in ds.ep})
        self.files = {s: h5py.File(ds.root / shards[s]["file"], "r") for s in used}

    def read(self, i: int) -> dict[str, np.ndarray]:
        j, r = self.ds.index[i]
        ep = self.ds.ep[j]
        f = self.files[ep["shard"]]
        a = ep["offset"] + int(r)
        out = {
            "pixels": f["pixels"][a : a + self.ds.T],
            "action": f["action"][a : a + self.ds.history],
        }
        for c in _PRIV_COLUMNS:
            out[c] = f[c][a : a + self.ds.T]
        return out

    def close(self) -> None:
        for f in self.files.values():
            f.close()


def make_smoke_corpus(out: Path) -> Path:
    """Collect the smoke corpus (``jepax collect preset=smoke``, ~15 s) into ``out``."""
    from jepax.cli import main

    main(["collect", "preset=smoke", f"out={out}"])
    return out


def measure(
    corpus: Path,
    windows: int,
    repeats: int,
    workers: list[int],
    seed: int,
    on_row: Callable[[dict], None] | None = None,
) -> dict:
    """The rows' windows/s; ``on_row`` gets the result so far after every timed row."""
    ds = WindowDataset(corpus, "train", history=3)
    n = min(windows, len(ds))
    order = np.random.default_rng(seed).permutation(len(ds))[:n].tolist()
    plain = PlainH5Windows(ds)

    def run_h5py() -> None:
        for i in order:
            plain.read(i)

    def run_getitem() -> None:
        for i in order:
            ds[i]

    def run_loader(w: int):
        def run() -> None:
            loader = DataLoader(Subset(ds, order), batch_size=BATCH, shuffle=False, num_workers=w)
            for _ in loader:
                pass

        return run

    group_batches = max(1, min(8, len(ds) // BATCH))
    plan = EpochPlan(ds, BATCH, group_batches, segment_windows=16, seed=seed)
    seg_windows = min(n, plan.num_groups * plan.group_size) // BATCH * BATCH

    def run_segments(w: int):
        def run() -> None:
            sampler = GroupBatchSampler(plan, lanes=LANES)
            data = SegmentBatches(ds, plan, cache_groups(LANES, w))
            loader = DataLoader(data, batch_size=None, sampler=sampler, num_workers=w)
            for _, _ in zip(range(seg_windows // BATCH), loader, strict=False):
                pass

        return run

    rows = {"h5py": run_h5py, "getitem": run_getitem}
    rows.update({f"loader_w{w}": run_loader(w) for w in workers})
    rows.update({f"segments_w{w}": run_segments(w) for w in workers})
    counts = {k: (seg_windows if k.startswith("segments") else n) for k in rows}
    run_h5py()  # untimed: warms the page cache so no row pays for a cold read
    frame_shape = list(next(iter(plain.files.values()))["pixels"].shape[1:])
    times: dict[str, list[float]] = {k: [] for k in rows}

    def result(complete: bool) -> dict:
        base = n / statistics.median(times["h5py"])
        res = {}
        for name, ts in times.items():
            if not ts:
                continue
            wps = counts[name] / statistics.median(ts)
            res[name] = {"windows_per_s": wps, "ratio_vs_h5py": wps / base, "seconds": ts}
        return {
            "corpus": str(corpus),
            "split": "train",
            "history": ds.history,
            "windows": n,
            "windows_in_split": len(ds),
            "frame_shape": frame_shape,
            "batch_size": BATCH,
            "repeats": repeats,
            "threads": torch.get_num_threads(),
            "complete": complete,
            "rows": res,
        }

    for _ in range(repeats):
        for name, fn in rows.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
            if on_row is not None:
                on_row(result(False))
    plain.close()
    return result(True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--corpus", type=Path, help="corpus directory (default: a new smoke corpus)")
    ap.add_argument("--windows", type=int, default=2048, help="windows read per row and repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 2], help="DataLoader workers")
    ap.add_argument("--threads", type=int, default=1, help="torch threads of the main process")
    ap.add_argument("--seed", type=int, default=0, help="seed of the window sample")
    ap.add_argument("--out", default="window_loading.json")
    ap.add_argument("--smoke", action="store_true", help="tiny run that only checks it works")
    a = ap.parse_args()
    if a.smoke:
        a.windows, a.repeats = 128, 1
    torch.set_num_threads(a.threads)
    with tempfile.TemporaryDirectory() as tmp:
        corpus = a.corpus or make_smoke_corpus(Path(tmp) / "corpus")
        res = measure(corpus, a.windows, a.repeats, a.workers, a.seed, lambda r: save(a.out, r))
    print(
        f"corpus={a.corpus or 'smoke (temporary)'} windows={res['windows']} "
        f"of {res['windows_in_split']} frame={res['frame_shape']} repeats={a.repeats} "
        f"threads={a.threads}"
    )
    for name, r in res["rows"].items():
        print(
            f"  {name:10s} {r['windows_per_s']:9.0f} windows/s  "
            f"x{r['ratio_vs_h5py']:.2f} vs plain h5py"
        )
    save(a.out, res)


def save(path: str, res: dict) -> None:
    """``res`` as JSON at ``path``, replaced whole (a run stopped by a time limit keeps the rows
    it measured, ``complete`` false)."""
    tmp = Path(path + ".tmp")
    tmp.write_text(json.dumps(res, indent=1))
    tmp.replace(path)


if __name__ == "__main__":
    main()
