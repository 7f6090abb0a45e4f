"""What a corpus directory was collected with: `collect.json`, checked before anything is written.

`jepax collect` resumes an interrupted collection by reusing the shards already written, which
is only right when they were produced by the same plan (suite, configurations, episode counts,
seed, image size, split, ...). So the first collection into a directory records its plan, and
each shard records the plan's fingerprint (attribute ``plan``); a later `jepax collect` into the
same directory with another plan refuses, naming what differs, and offers a new ``out=`` or
``fresh=true`` (which removes the old corpus first). Settings that do not change the data
(workers, the array job's shard index / count, the stage) are not part of the plan.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

from jepax.data.corpus import MANIFEST, SCHEMA_VERSION, SHARD_SUFFIX, CorpusError, write_json_atomic
from jepax.dirkind import MARKER, DirKindError, check_kind, claim_dir

PLAN_FILE = "collect.json"
NOT_PLAN = ("out", "workers", "shard_index", "shard_count", "stage", "fresh", "preset", "codec")
"""Collect settings that do not change what is collected (``codec`` is lossless: a resumed
collection may write its new shards in another codec; each shard records its own)."""
CORPUS_FILES = (MANIFEST, PLAN_FILE, "calibration.json", "collect_config.json")


def plan_of(settings: dict) -> dict:
    """The identity of a collection: its settings without the `NOT_PLAN` ones."""
    plan = {k: v for k, v in settings.items() if k not in NOT_PLAN}
    return {"schema_version": SCHEMA_VERSION, **plan}


def plan_fingerprint(plan: dict) -> str:
    return hashlib.sha256(json.dumps(plan, sort_keys=True).encode()).hexdigest()[:16]


def _diff(old: dict, new: dict) -> str:
    keys = sorted(k for k in old.keys() | new.keys() if old.get(k) != new.get(k))
    shown = ", ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in keys[:4])
    return shown + (f" and {len(keys) - 4} more" if len(keys) > 4 else "")


def claim(out: Path, settings: dict, fresh: bool, log=print) -> str:
    """Make `out` the corpus directory of this plan; return the plan's fingerprint.

    ``fresh`` removes an existing corpus in `out` (its shards, manifest, plan and calibration;
    nothing else) first. Otherwise an `out` with another plan, or with corpus files but no plan
    (made by an older jepax or by `jepax import-lewm`), is refused before anything is written.

    Raises:
        CorpusError: `out` holds a corpus of another plan.
    """
    out = Path(out)
    plan = plan_of(settings)
    path = out / PLAN_FILE
    how = "use another out=, or fresh=true to replace it"
    try:
        check_kind(out, "corpus", "jepax collect")  # never a run's or an experiment's files
    except DirKindError as e:
        raise CorpusError(str(e)) from None
    if fresh:
        removed = [n for n in (*CORPUS_FILES, MARKER) if (out / n).exists()]
        for n in removed:
            (out / n).unlink()
        if (out / "shards").is_dir():
            shutil.rmtree(out / "shards")
            removed.append("shards/")
        if removed:
            log(f"collect: fresh=true, removed {', '.join(removed)} from {out}")
    elif path.is_file():
        try:
            old = json.loads(path.read_text())
        except ValueError as e:
            raise CorpusError(f"{path}: not valid JSON ({e}); {how}") from None
        if old != plan:
            raise CorpusError(
                f"{out} is a corpus collected with another plan ({_diff(old, plan)}); {how}"
            )
    elif (out / MANIFEST).exists() or any((out / "shards").glob(f"*{SHARD_SUFFIX}")):
        raise CorpusError(
            f"{out} holds a corpus without {PLAN_FILE} (another jepax version or an import); {how}"
        )
    claim_dir(out, "corpus", "jepax collect", plan={"plan": plan_fingerprint(plan)})
    if not path.is_file():
        write_json_atomic(path, plan)
    return plan_fingerprint(plan)


def check_plan(out: Path, settings: dict) -> None:
    """Refuse to reuse the corpus in ``out`` unless it was collected with the plan of
    ``settings`` (what a finished `collect` stage of a demo checks before it is skipped).

    Raises:
        CorpusError: ``out`` holds a corpus of another plan, or one without a recorded plan.
    """
    path = Path(out) / PLAN_FILE
    how = "use another out=, or fresh=true to start it over"
    try:
        old = json.loads(path.read_text())
    except OSError:
        raise CorpusError(
            f"{out} holds a corpus without {PLAN_FILE} (another jepax version or an import), "
            f"not one of this plan; {how}"
        ) from None
    except ValueError as e:
        raise CorpusError(f"{path}: not valid JSON ({e}); {how}") from None
    new = plan_of(settings)
    if old != new:
        raise CorpusError(
            f"{out} is a corpus collected with another plan ({_diff(old, new)}); {how}"
        )


def check_shard_plan(shard: Path, fingerprint: str) -> None:
    """Refuse to reuse a finished shard written by another plan (its ``plan`` attribute)."""
    import h5py

    try:
        with h5py.File(shard, "r") as f:
            found = f.attrs.get("plan")
    except OSError:
        return  # unreadable: the caller's validation deletes and rewrites it
    if found is None or str(found) != fingerprint:
        raise CorpusError(
            f"{shard}: written by collection plan {found!r}, not this one ({fingerprint}); "
            "use another out=, or fresh=true to replace the corpus"
        )
