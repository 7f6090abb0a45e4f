"""What a directory jepax writes is: ``.jepax-dir.json`` names its kind and what made it.

Every command that writes a directory claims it first (``claim_dir``): a corpus (`jepax
collect`, `jepax import-lewm`), a run (`jepax train`), an experiment (`jepax demo`, `jepax
sweep`), an export (`jepax export`), evaluation results (`jepax probe`, `jepax control`: latents,
forecast, decode, control.json) or a report. The claim refuses, in one line and before anything
is written, a directory of another kind (a run's files into a corpus, a corpus into a run) or,
where the caller gives one, of another plan; ``fresh=true`` empties only a directory of its own
kind. Directories written before the marker existed are recognised by their files
(``infer_kind``) and get the marker on their next claim.

    claim_dir(out, "corpus", plan={"fingerprint": fp}, command="jepax collect")
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

from jepax.atomic import write_text_atomic
from jepax.errors import UsageError

MARKER = ".jepax-dir.json"
KINDS = ("corpus", "run", "experiment", "export", "eval", "report", "action-prior")
"""The kinds of directory jepax writes (``eval``: a run's or a reference's evaluation results:
latents.npz, forecast.json, decode.json, control.json, imagine.json)."""

_SIGNS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("corpus", ("manifest.json", "collect.json", "shards")),
    ("run", ("meta.json", "resolved.yaml", "ckpt")),
    ("action-prior", ("action_prior",)),
    ("export", ("weights.pt",)),
    ("experiment", ("runs", "refs", "sweep.json")),
    ("eval", ("control.json", "forecast.json", "decode.json", "latents.npz", "imagine.json")),
    ("report", ("report.md", "report.json")),
)
"""The files that mark each kind in a directory without a marker (first match wins: a run
holds an ``eval/`` folder and a ``deploy/`` export, which are not its own top-level files)."""


class DirKindError(UsageError):
    """A directory holds another kind of jepax output, or one made by another plan."""


def read_marker(path: Path) -> dict | None:
    """The marker of ``path`` (None: none, or unreadable)."""
    try:
        marker = json.loads((Path(path) / MARKER).read_text())
    except (OSError, ValueError):
        return None
    return marker if isinstance(marker, dict) and marker.get("kind") in KINDS else None


def infer_kind(path: Path) -> str | None:
    """The kind of a directory without a marker, from its files (None: none recognised)."""
    path = Path(path)
    if not path.is_dir():
        return None
    names = {p.name for p in path.iterdir()}
    for kind, signs in _SIGNS:
        if names & set(signs):
            return kind
    return None


def kind_of(path: Path) -> str | None:
    """The kind of ``path``: its marker's, else inferred from its files."""
    marker = read_marker(path)
    return marker["kind"] if marker else infer_kind(path)


def _a(kind: str) -> str:
    return f"an {kind}" if kind[0] in "aeiou" else f"a {kind}"


def _made_by(path: Path) -> str:
    marker = read_marker(path)
    if marker and marker.get("command"):
        return f" (made by `{marker['command']}`)"
    return ""


def _foreign(path: Path) -> list[str]:
    """Entries of ``path`` that are not jepax locks or the marker."""
    return sorted(
        p.name for p in path.iterdir() if not (p.name == MARKER or p.name.startswith(".jepax-"))
    )


def _diff(old: dict, new: dict) -> str:
    keys = sorted(k for k in old.keys() | new.keys() if old.get(k) != new.get(k))
    shown = ", ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in keys[:4])
    return shown + (f" and {len(keys) - 4} more" if len(keys) > 4 else "")


def check_kind(path: Path, kind: str, command: str) -> None:
    """Refuse ``path`` if it is a file or a directory of another kind than ``kind``.

    Raises:
        DirKindError: one line naming what ``path`` is and what to do.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise DirKindError(f"{command}: out={path} is a file, not a directory")
    found = kind_of(path)
    if found is not None and found != kind:
        raise DirKindError(
            f"{command}: {path} is {_a(found)} directory{_made_by(path)}, not {_a(kind)} "
            "directory; use another out="
        )


def claim_dir(
    path: str | Path,
    kind: str,
    command: str,
    plan: dict | None = None,
    fresh: bool = False,
    keep: tuple[str, ...] = (),
) -> Path:
    """Make ``path`` a directory of ``kind`` (created if absent) and record the marker.

    Args:
        path: the directory.
        kind: one of `KINDS`.
        command: the command line's name (``jepax collect``), for messages and the marker.
        plan: what makes this directory this one (a corpus's plan fingerprint, an experiment's
            command and environment); a recorded plan that differs is refused. None: no check.
        fresh: empty the directory first; only one of this kind (or empty) is emptied.
        keep: names ``fresh`` leaves in place (the caller's own lock file).

    Raises:
        DirKindError: ``path`` is a file, a directory of another kind or plan, or ``fresh``
            would delete files jepax did not write; nothing is written or deleted then.
    """
    assert kind in KINDS, kind
    path = Path(path)
    check_kind(path, kind, command)
    marker = read_marker(path)
    if fresh and path.is_dir():
        if kind_of(path) is None and _foreign(path):
            shown = ", ".join(_foreign(path)[:4])
            raise DirKindError(
                f"{command}: fresh=true would delete {path} ({shown}), which is not "
                f"{_a(kind)} directory jepax wrote; use another out="
            )
        for p in path.iterdir():
            if p.name in keep or p.name.startswith(".jepax-") and p.name.endswith(".lock"):
                continue
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
        marker = None
    elif marker and plan is not None and marker.get("plan") not in (None, plan):
        raise DirKindError(
            f"{command}: {path} is {_a(kind)} directory of another plan "
            f"({_diff(marker['plan'], plan)}){_made_by(path)}; use another out="
            + (", or fresh=true to replace it" if kind in ("corpus", "experiment") else "")
        )
    path.mkdir(parents=True, exist_ok=True)
    if marker is None or (plan is not None and marker.get("plan") is None):
        record = {
            "kind": kind,
            "plan": plan,
            "command": command,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        }
        write_text_atomic(path / MARKER, json.dumps(record, indent=2, default=str) + "\n")
    return path
