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
    if t is not None and not t.get("finished", True) and not allow_partial:
        raise RunMismatchError(
            f"{run} trained {t.get('steps')} of {t.get('budget_steps')} steps (unfinished): "
            "finish it (the same `jepax train ... out=` resumes) or pass allow_partial=true"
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
