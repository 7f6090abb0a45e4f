"""What a run is, for the commands that read one: refuse the wrong run, warn on the wrong corpus.

A jepax run directory records, in ``meta.json``, the fingerprint of the corpus it was trained on
(``corpus_fingerprint``) and how far it trained (``training``: steps, budget,
finished, convergence). Evaluation (``probe latents``, ``probe imagine``, ``control``) reads both
through ``check_evaluable`` before loading the model. A LeWM checkpoint folder (no meta.json)
passes unchecked: it carries no such record.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

from jepax.data.corpus import json_default, read_manifest
from jepax.envs.suites import suite_name


class RunMismatchError(ValueError):
    """A run directory holds a run of another corpus or config, or one not fit to evaluate."""


HARDWARE_KEYS = (
    "num_workers",
    "logger",
    "compile",
    "compile_backend",
    "optimizer_kernel",
    "accelerator",
    "devices",
    "num_nodes",
    "strategy",
    "progress",
    "resume",
    "stop_after_epochs",
    "val_points",
    "convergence",
    "snapshots",
    "snapshot_cooldown",
)
"""Train settings that do not change what is learned (validation never changes the trajectory:
``jepax.train``'s ``_validation_mode``), so a run may be resumed with other values of them, and
runs that differ only in them are compared like for like."""

_NOT_COMPARED = frozenset(
    # where things are and what ran them, not what was trained or measured
    {"latents", "data", "run", "out", "prior", "torch", "python", "threads", "device"}
    # how fast, not what: batched control gives the sequential results (tests), eval batches
    # are a memory setting
    | {"plan_batch", "eval_batch", "wall_s", "units", "kind", "preset"}
)


def flatten(d: dict, prefix: str = "", skip: frozenset[str] = frozenset()) -> dict:
    """A nested dict as ``{"a.b.c": value}`` (under ``prefix``), leaving out keys in ``skip``
    at any depth."""
    out = {}
    for k, v in d.items():
        if k in skip:
            continue
        key = f"{prefix}.{k}" if prefix else str(k)
        out.update(flatten(v, key, skip) if isinstance(v, dict) else {key: v})
    return out


def comparison_identity(config: dict, meta: dict | None, evals: dict[str, dict | None]) -> dict:
    """What two runs of a comparison must share apart from their arm and seed, flattened to
    ``{key: value}``: the corpus (fingerprint), the training budget in optimizer steps, the model
    sizes, every train setting that changes the trajectory (batch, optimiser, loss, precision),
    and the protocols of the probes and of control that produced their numbers. Keys a run's
    records do not hold (an older run, a LeWM checkpoint) are left out.

    Args:
        config: the run's config.yaml as a dict.
        meta: its meta.json (None: none).
        evals: its eval records by name (``forecast``, ``decode``, ``control``; None: absent).
    """
    meta = meta or {}
    out: dict = {}
    if meta.get("corpus_fingerprint"):
        out["corpus"] = meta["corpus_fingerprint"]
    budget = (meta.get("training") or {}).get("budget_steps")
    if budget is not None:  # the budget in steps, whichever of epochs / steps set it
        out["budget (optimizer steps)"] = budget
    if isinstance(config.get("model"), dict):
        out.update(flatten(config["model"], "model", _NOT_COMPARED))
    if isinstance(config.get("train"), dict):
        train = {k: v for k, v in config["train"].items() if k not in HARDWARE_KEYS}
        for key in ("epochs", "steps"):  # the budget above says it
            train.pop(key, None)
        out.update(flatten(train, "train", _NOT_COMPARED))
    for name in ("forecast", "decode", "control"):
        protocol = (evals.get(name) or {}).get("protocol")
        if isinstance(protocol, dict):
            out.update(flatten(protocol, f"{name} protocol", _NOT_COMPARED))
    return out


def identity_differences(identities: dict[str, dict]) -> dict[str, dict[str, object]]:
    """The keys whose values differ between runs, as ``{key: {run label: value}}``, over the
    keys every run records (a key only some runs hold is not a difference: older runs lack
    newer fields)."""
    if len(identities) < 2:
        return {}
    shared = set.intersection(*(set(i) for i in identities.values()))
    out = {}
    for key in sorted(shared):
        values = {label: ident[key] for label, ident in identities.items()}
        if len({json.dumps(v, sort_keys=True, default=str) for v in values.values()}) > 1:
            out[key] = values
    return out


def corpus_fingerprint(manifest: dict) -> str:
    """A short hash of what makes a corpus this corpus: suite, configurations, tiers, image
    size, action layout, schema, every episode's (configuration, tier, seed, length, split)
    and the shards' noise settings. Two collections with the same settings give the same
    fingerprint (collection is deterministic); a moved corpus keeps it."""
    identity = {
        "schema_version": manifest.get("schema_version"),
        "suite": suite_name(manifest),
        "configs": manifest.get("configs"),
        "tiers": manifest.get("tiers"),
        "image_size": manifest.get("image_size"),
        "action": manifest.get("action"),
        "episodes": [
            [e.get("config"), e.get("tier"), e.get("seed"), e.get("length"), e.get("split")]
            for e in manifest["episodes"]
        ],
        "noise": [
            [s.get("config"), s.get("tier"), s.get("k"), s.get("sigma_p"), s.get("sigma_a")]
            for s in manifest["shards"]
        ],
    }
    # The camera is part of what a corpus is; corpora of the default camera (and those written
    # before cameras were recorded) keep the fingerprint they always had.
    if manifest.get("camera", "front") not in ("front", "lewm"):
        identity["camera"] = manifest["camera"]
    blob = json.dumps(identity, sort_keys=True, default=json_default).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def run_meta(run: str | Path) -> dict | None:
    """The run's meta.json, or None for a folder without one (a LeWM checkpoint)."""
    path = Path(run) / "meta.json"
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except ValueError as e:
        raise RunMismatchError(f"{path}: not valid JSON ({e})") from None


def check_evaluable(run: str | Path, data: str | Path | None, allow_partial: bool) -> None:
    """Refuse a run that did not finish its budget (unless ``allow_partial``); warn loudly, on
    stderr, when ``data`` is not the corpus the run was trained on.

    Raises:
        RunMismatchError: the run is unfinished and ``allow_partial`` is false.
    """
    meta = run_meta(run)
    if meta is None:
        return
    t = meta.get("training")
    if not allow_partial and (t is None or not t.get("finished", True)):
        done = (
            f"trained {t.get('steps')} of {t.get('budget_steps')} steps"
            if t is not None
            else "has no training record in meta.json (stopped, killed or still running)"
        )
        raise RunMismatchError(
            f"{run} {done} (unfinished): finish it (the same `jepax train ... out=` resumes) "
            "or pass allow_partial=true"
        )
    trained_on = meta.get("corpus_fingerprint")
    if data is None or not trained_on:
        return
    here = corpus_fingerprint(read_manifest(Path(data)))
    if here != trained_on:
        print(
            f"WARNING: {run} was trained on corpus {trained_on}, but {data} is corpus {here}: "
            "these numbers are for another corpus than the run's",
            file=sys.stderr,
            flush=True,
        )


def git_commit(start: Path | None = None) -> str | None:
    """The commit checked out in the repository holding ``start`` (read from .git, no git)."""
    here = (start or Path(__file__)).resolve()
    for d in [here, *here.parents]:
        git = d / ".git"
        if git.is_file():  # worktree / submodule: "gitdir: <path>"
            git = (d / git.read_text().split(":", 1)[1].strip()).resolve()
        if not git.is_dir():
            continue
        head = (git / "HEAD").read_text().strip()
        if not head.startswith("ref:"):
            return head
        ref = head.split(" ", 1)[1]
        for base in (git, git.parent / "commondir"):
            if (base / ref).is_file():
                return (base / ref).read_text().strip()
        packed = git / "packed-refs"
        if packed.is_file():
            for line in packed.read_text().splitlines():
                if line.endswith(" " + ref):
                    return line.split(" ", 1)[0]
        return None
    return None
