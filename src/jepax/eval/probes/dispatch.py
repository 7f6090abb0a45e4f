"""`jepax probe <kind>`: run one probe from a composed
:class:`~jepax.eval.probes.config.ProbeConfig`.

Each kind is a function ``(ProbeConfig, protocol_of) -> dict`` in :data:`PROBES`; the
dispatcher (:func:`run_probe`) writes the dict as ``<out>/<kind>.json`` (atomically) and prints
a summary. ``protocol_of`` (:data:`ProtocolOf`, from the pipelines) gives the
forecast protocol ``probe.protocol=auto`` resolves to; the kinds without a forecast fit ignore
it.
The kinds that read a latents file share :func:`load_inputs`, so their ``protocol`` records
carry the same file, split and fit description. Kinds that need a run directory or a corpus
(``latents``, ``imagine``) register here the same way.
"""

from __future__ import annotations

import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from jepax.envs.suites import corpus_suite_name
from jepax.errors import UsageError
from jepax.eval.probes.config import ProbeConfig, ResolvedFit, resolve_fit
from jepax.eval.probes.latents import Latents, load_latents, resolve_split
from jepax.identity import check_evaluable


def load_inputs(c: ProbeConfig) -> tuple[Latents, np.ndarray, dict]:
    """Load ``c.latents`` and its split; return ``(latents, split (N,), protocol record)``."""
    if not c.latents:
        raise UsageError(f"jepax probe {c.kind}: latents=<file> is required")
    lat = load_latents(c.latents)
    split, split_info = resolve_split(lat, c.split.eval_fraction, c.split.seed)
    protocol = {
        "kind": c.kind,
        "preset": c.preset,
        "latents": str(Path(c.latents).resolve()),
        "rows": lat.n,
        "dim": lat.dim,
        "action_dim": int(lat.action.shape[1]),
        "split": split_info,
        "torch": torch.__version__,
        "python": platform.python_version(),
        "threads": torch.get_num_threads(),
    }
    return lat, split, protocol


ProtocolOf = Callable[[str], str]
"""A suite's name -> the forecast probe protocol of its family (``multitask`` | ``singletask``):
`jepax probe` is handed its pipeline's (`jepax.pipelines.Pipeline.probe_protocol`), as this
layer is below the pipelines."""


def auto_protocol(latents: str | Path, protocol_of: ProtocolOf) -> str:
    """The probe protocol of the suite of the corpus the latents were encoded from, as its
    family says (`protocol_of`; singletask for LeWM's and other single-task envs), else
    multitask.

    The corpus is the ``data`` entry of the latents file's sidecar JSON (written by
    ``jepax probe latents``); without a sidecar or a readable manifest: multitask.
    """
    sidecar = Path(latents).with_suffix(".json")
    try:
        name = corpus_suite_name(json.loads(sidecar.read_text())["data"])
    except (OSError, KeyError, ValueError):
        return "multitask"
    return protocol_of(name) if name else "multitask"


def _forecast_fit(c: ProbeConfig, protocol_of: ProtocolOf) -> ResolvedFit:
    """The forecast fit settings with ``probe.protocol=auto`` resolved from the latents' suite:
    a resolved record (``protocol`` in the result), the config itself left as given."""
    asked = str(c.probe.protocol)
    auto = auto_protocol(c.latents, protocol_of) if asked == "auto" else None
    return resolve_fit(c.probe, "forecast", auto)


def probe_forecast(c: ProbeConfig, protocol_of: ProtocolOf) -> dict:
    """Fresh-predictor forecast probe -> ``forecast.json`` (:mod:`jepax.eval.probes.forecast`)."""
    from jepax.eval.probes.forecast import forecast_probe

    lat, split, protocol = load_inputs(c)
    fit = _forecast_fit(c, protocol_of)
    t0 = time.perf_counter()
    r = forecast_probe(lat.z, lat.action, lat.episode, split, fit, progress=c.progress)
    protocol.update(fit.to_dict(), **r.pop("data"), wall_s=time.perf_counter() - t0)
    return {**r, "protocol": protocol}


def probe_decode(c: ProbeConfig, protocol_of: ProtocolOf) -> dict:
    """Decoding probe -> ``decode.json`` (:mod:`jepax.eval.probes.decode`)."""
    from jepax.eval.probes.decode import decode_probe

    lat, split, protocol = load_inputs(c)
    if lat.target is None:
        raise UsageError(f"{lat.path}: the decoding probe needs `target` and `target_groups`")
    fit = resolve_fit(c.probe, "decode")
    t0 = time.perf_counter()
    r = decode_probe(lat.z, lat.target, lat.target_groups, split, fit, progress=c.progress)
    d = fit.to_dict()
    for unused in ("head", "history", "horizon"):  # forecast-only fields
        d.pop(unused)
    protocol.update(d, **r.pop("data"), wall_s=time.perf_counter() - t0)
    return {**r, "protocol": protocol}


def probe_rank(c: ProbeConfig, protocol_of: ProtocolOf) -> dict:
    """Rank-controlled forecastability -> ``rank.json`` (:mod:`jepax.eval.probes.rank`)."""
    from jepax.eval.probes.rank import rank_probe

    lat, split, protocol = load_inputs(c)
    fit = _forecast_fit(c, protocol_of)
    t0 = time.perf_counter()
    r = rank_probe(
        lat.z,
        lat.action,
        lat.episode,
        split,
        fit,
        list(c.rank.ks),
        native=c.rank.native,
        progress=c.progress,
    )
    protocol.update(
        fit.to_dict(),
        ks=list(c.rank.ks),
        basis="PCA of centred raw latents of the fit episodes, applied to all rows",
        effective_rank_of="covariance of the fit rows (projected rows for k)",
        wall_s=time.perf_counter() - t0,
    )
    return {**r, "protocol": protocol}


def probe_latents(c: ProbeConfig, protocol_of: ProtocolOf) -> dict:
    """Encode a corpus with a frozen deployed encoder -> the latents file ``c.out``."""
    from jepax.eval.probes.encode import encode_corpus

    if not c.run or not c.data or not c.out:
        raise UsageError("jepax probe latents needs run=<run dir> data=<corpus> out=<file.npz>")
    check_evaluable(c.run, c.data, c.allow_partial)
    e = c.encode
    return encode_corpus(c.run, c.data, c.out, tuple(e.splits), e.batch, e.device, e.max_episodes)


def probe_imagine(c: ProbeConfig, protocol_of: ProtocolOf) -> dict:
    """Imagined trajectories of a run's own predictor -> ``imagine.json`` + ``imagine.png``
    (:mod:`jepax.eval.probes.imagine`)."""
    from jepax.eval.probes.encode import pick_device
    from jepax.eval.probes.imagine import imagine_probe

    if not c.run or not c.data or not c.out:
        raise UsageError("jepax probe imagine needs run=<run dir> data=<corpus> out=<dir>")
    check_evaluable(c.run, c.data, c.allow_partial)
    fit = resolve_fit(c.probe, "decode")
    device = pick_device(c.encode.device)
    return imagine_probe(
        c.run,
        c.data,
        c.out,
        c.imagine,
        fit,
        batch=c.encode.batch,
        device=device,
        progress=c.progress,
    )


PROBES: dict[str, Callable[[ProbeConfig, ProtocolOf | None], dict]] = {
    "latents": probe_latents,
    "forecast": probe_forecast,
    "decode": probe_decode,
    "rank": probe_rank,
    "imagine": probe_imagine,
}


def _json_safe(x):
    """NaN/inf -> None (strict JSON); numpy scalars -> Python."""
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_json(path: Path, obj: dict) -> Path:
    """Write ``obj`` as strict JSON atomically (temporary name, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(_json_safe(obj), indent=2, allow_nan=False) + "\n")
    os.replace(tmp, path)
    return path


def _summary(kind: str, r: dict) -> str:
    if kind == "forecast":
        return (
            f"drift_mean {r['drift_mean']:.4f}  raw_mean {r['raw_mean']:.4f}  "
            f"copy_mean {r['copy_mean']:.4f}  ({r['protocol']['eval_starts']} starts)"
        )
    if kind == "decode":
        return "  ".join(f"R2[{g}] {v:.4f}" for g, v in r["r2"].items())
    if kind == "rank":
        lines = [f"{'projection':>10} {'eff.rank':>9} {'retained':>9} {'drift':>8}"]
        for row in r["rows"]:
            lines.append(
                f"{row['projection']:>10} {row['effective_rank']:9.2f} "
                f"{row['retained_variance']:9.3f} {row['drift_mean']:8.4f}"
            )
        lines += [f"skipped k={s['k']}: {s['reason']}" for s in r["skipped"]]
        return "\n".join(lines)
    if kind == "imagine":
        d = r["decoder"]
        return (
            f"mean terminal error {r['mean_terminal_error_cm']:.2f} cm "
            f"({r['protocol']['cycles_evaluated']} cycles; decoder floor "
            f"{r['mean_decoder_terminal_error_cm']:.2f} cm)  decoder R2 "
            + "  ".join(f"[{g}] {v:.4f}" for g, v in d["r2"].items())
        )
    return ""


def run_probe(
    cfg: DictConfig | ProbeConfig,
    protocol_of: ProtocolOf,
    default_out: str | None = None,
) -> Path:
    """Run the probe ``cfg.kind`` and write ``<out>/<kind>.json``.

    Args:
        cfg: the composed config (schema :class:`ProbeConfig`).
        default_out: output directory when ``cfg.out`` is unset.
        protocol_of: the forecast protocol of a suite's family (:data:`ProtocolOf`), what
            ``probe.protocol=auto`` resolves to.

    Returns:
        The JSON file written.
    """
    if not isinstance(cfg, ProbeConfig):
        cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(ProbeConfig), cfg))
    if cfg.kind not in PROBES:
        raise UsageError(f"jepax probe: unknown probe {cfg.kind!r}; probes: {', '.join(PROBES)}")
    out = Path(cfg.out or default_out or Path("runs") / f"probe-{time.strftime('%Y%m%d-%H%M%S')}")
    by_run = cfg.kind in ("latents", "imagine")
    source = f"run={cfg.run} data={cfg.data}" if by_run else f"latents={cfg.latents}"
    print(f"jepax probe {cfg.kind}: {source} -> {out}", file=sys.stderr)
    try:
        result = PROBES[cfg.kind](cfg, protocol_of)
    except ValueError as e:  # bad data or settings: report without a traceback
        raise UsageError(f"jepax probe {cfg.kind}: {e}") from e
    if cfg.kind == "latents":  # the protocol goes beside the latents file
        out = out if out.suffix == ".npz" else out.with_name(out.name + ".npz")
        path = write_json(out.with_suffix(".json"), result)
        print(f"latents ({result['rows']} rows, D={result['dim']}) written to {out}")
        return out
    path = write_json(out / f"{cfg.kind}.json", result)
    print(_summary(cfg.kind, result))
    print(f"{cfg.kind} results written to {path}")
    return path
