"""Latents files: the interface between frozen encoders and the representation probes.

A latents file is a NumPy ``.npz`` archive (written by :func:`save_latents`, read by
:func:`load_latents`) with one row per corpus row (N rows, D latent, A action, K target dims):

=================  ==============  =============================================================
key                dtype, shape    meaning
=================  ==============  =============================================================
``z``              float32 (N, D)  the frozen latent of each row; finite
``action``         float32 (N, A)  the action chunk applied at row i, leading from row i to row
                                   i + 1 (an episode's last action has no successor and is
                                   never used)
``episode``        int64 (N,)      episode id; the rows of an episode are contiguous and in
                                   time order
``target``         float32 (N, K)  optional: physical variables for the decoding probe, in the
                                   units in which R^2 should pool a group's columns (the paper:
                                   normalised object position, flattened 3x3 rotation,
                                   normalised effector position)
``target_groups``  str (JSON)      required with ``target``: ``{"group": [column, ...], ...}``
``split``          int8 (N,)       optional: 0 = fit, 1 = evaluate, constant within an episode;
                                   when absent the probes draw an episode-level split
                                   (:func:`episode_split`)
=================  ==============  =============================================================

Any encoder can be probed: write its latents in this layout.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REQUIRED = ("z", "action", "episode")
OPTIONAL = ("target", "target_groups", "split")


class LatentsFileError(ValueError):
    """A latents file (or the arrays about to be written as one) breaks the documented layout."""


@dataclass
class Latents:
    """The validated content of a latents file (see the module docstring for the layout)."""

    z: np.ndarray
    """float32 (N, D)."""
    action: np.ndarray
    """float32 (N, A)."""
    episode: np.ndarray
    """int64 (N,)."""
    target: np.ndarray | None = None
    """float32 (N, K) or None."""
    target_groups: dict[str, list[int]] | None = None
    """Group name -> column indices into ``target``."""
    split: np.ndarray | None = None
    """int8 (N,), 0 = fit / 1 = evaluate, or None."""
    path: str = "<memory>"
    """Where the arrays came from (used in error messages)."""

    @property
    def n(self) -> int:
        return int(self.z.shape[0])

    @property
    def dim(self) -> int:
        return int(self.z.shape[1])


def _fail(path: str, msg: str) -> None:
    raise LatentsFileError(f"{path}: {msg}")


def _parse_groups(text: str, k: int, path: str) -> dict[str, list[int]]:
    try:
        groups = json.loads(text)
    except json.JSONDecodeError as e:
        _fail(path, f"target_groups is not valid JSON ({e}); expected {{'group': [columns]}}")
    if not isinstance(groups, dict) or not groups:
        _fail(path, "target_groups must be a non-empty JSON object {'group': [columns]}")
    out: dict[str, list[int]] = {}
    for name, cols in groups.items():
        if (
            not isinstance(cols, list)
            or not cols
            or not all(isinstance(c, int) and not isinstance(c, bool) for c in cols)
        ):
            _fail(path, f"target_groups[{name!r}] must be a non-empty list of ints, got {cols!r}")
        bad = [c for c in cols if not 0 <= c < k]
        if bad:
            _fail(path, f"target_groups[{name!r}] has columns {bad} outside [0, {k}) of target")
        out[str(name)] = [int(c) for c in cols]
    return out


def validate(
    arrays: dict[str, np.ndarray], path: str = "<memory>", *, strict_dtypes: bool = True
) -> Latents:
    """Check arrays against the latents layout and return them as :class:`Latents`.

    Args:
        arrays: key -> array, as read from the ``.npz`` (``target_groups`` a 0-d str array
            or a str).
        path: the file name, for error messages.
        strict_dtypes: require the documented dtypes exactly (reading); when False, floats
            and integers are cast to them (writing).

    Returns:
        The validated latents.

    Raises:
        LatentsFileError: a missing key, wrong dtype or shape, an N mismatch, non-finite
            values, non-contiguous episodes, a bad split or bad ``target_groups``.
    """
    missing = [k for k in REQUIRED if k not in arrays]
    if missing:
        _fail(path, f"missing key(s) {missing}; a latents file needs {list(REQUIRED)}")
    unknown = sorted(set(arrays) - set(REQUIRED) - set(OPTIONAL))
    if unknown:
        _fail(path, f"unknown key(s) {unknown}; allowed: {list(REQUIRED + OPTIONAL)}")

    def arr(key: str, dtype: type, ndim: int, kind: str) -> np.ndarray:
        a = np.asarray(arrays[key])
        if a.ndim != ndim:
            want = "(N, ·)" if ndim == 2 else "(N,)"
            _fail(path, f"{key} must have shape {want}, got {a.shape}")
        if a.dtype != dtype:
            if strict_dtypes or a.dtype.kind not in kind:
                _fail(path, f"{key} must be {np.dtype(dtype).name}, got {a.dtype}")
            a = a.astype(dtype)
        return np.ascontiguousarray(a)

    z = arr("z", np.float32, 2, "f")
    n = z.shape[0]
    if n == 0 or z.shape[1] == 0:
        _fail(path, f"z must be a non-empty (N, D) array, got {z.shape}")
    action = arr("action", np.float32, 2, "f")
    episode = arr("episode", np.int64, 1, "iu")
    target = arr("target", np.float32, 2, "f") if "target" in arrays else None
    split = arr("split", np.int8, 1, "iub") if "split" in arrays else None
    for key, a in (("action", action), ("episode", episode), ("target", target), ("split", split)):
        if a is not None and a.shape[0] != n:
            _fail(path, f"{key} has {a.shape[0]} rows but z has N = {n}")
    for key, a in (("z", z), ("action", action), ("target", target)):
        if a is not None and not np.isfinite(a).all():
            bad = int((~np.isfinite(a)).any(axis=1).sum())
            _fail(path, f"{key} has NaN/inf values in {bad} row(s); every value must be finite")

    # Contiguity: each episode id occupies exactly one block of consecutive rows.
    starts = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
    ids = episode[starts]
    if len(np.unique(ids)) != len(ids):
        vals, counts = np.unique(ids, return_counts=True)
        _fail(
            path,
            f"rows of episode(s) {vals[counts > 1][:5].tolist()} are not contiguous; "
            "each episode's rows must be one block in time order",
        )

    if split is not None:
        bad = np.setdiff1d(np.unique(split), [0, 1])
        if bad.size:
            _fail(path, f"split must hold 0 (fit) or 1 (evaluate), got values {bad.tolist()}")
        first = np.repeat(split[starts], np.diff(np.r_[starts, n]))
        mixed = np.unique(episode[split != first])
        if mixed.size:
            _fail(
                path,
                f"split changes inside episode(s) {mixed[:5].tolist()}; it is episode-level "
                "(constant within an episode)",
            )

    groups = None
    if ("target" in arrays) != ("target_groups" in arrays):
        _fail(path, "target and target_groups come together (target_groups names its columns)")
    if target is not None:
        raw = arrays["target_groups"]
        text = raw if isinstance(raw, str) else np.asarray(raw)
        if not isinstance(text, str):
            if text.ndim != 0 or text.dtype.kind not in "US":
                _fail(
                    path,
                    f"target_groups must be JSON text (0-d str), got {text.dtype} {text.shape}",
                )
            text = str(text[()])
        groups = _parse_groups(text, target.shape[1], path)

    return Latents(z, action, episode, target, groups, split, path)


def load_latents(path: str | os.PathLike) -> Latents:
    """Read and validate a latents file.

    Args:
        path: the ``.npz`` file.

    Returns:
        The validated :class:`Latents`.

    Raises:
        LatentsFileError: the file is missing, unreadable or breaks the layout.
    """
    p = str(path)
    if not Path(p).is_file():
        _fail(p, "no such latents file")
    try:
        with np.load(p, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except (OSError, ValueError) as e:
        _fail(p, f"cannot read as a .npz latents file ({e})")
    return validate(arrays, p, strict_dtypes=True)


def save_latents(
    path: str | os.PathLike,
    z: np.ndarray,
    action: np.ndarray,
    episode: np.ndarray,
    *,
    target: np.ndarray | None = None,
    target_groups: dict[str, list[int]] | None = None,
    split: np.ndarray | None = None,
) -> Path:
    """Validate and write a latents file atomically (temporary name in the same directory,
    then rename), so a reader never sees a half-written file.

    Args:
        path: destination; ``.npz`` is appended when missing.
        z: (N, D) latents (floats are cast to float32).
        action: (N, A) action chunks, ``action[i]`` leading from row i to row i + 1.
        episode: (N,) integer episode ids, rows of an episode contiguous and in time order.
        target: optional (N, K) decoding targets.
        target_groups: required with ``target``: group name -> column indices.
        split: optional (N,) episode-level split, 0 = fit, 1 = evaluate.

    Returns:
        The path written.

    Raises:
        LatentsFileError: the arrays break the layout (nothing is written).
    """
    p = Path(path)
    if p.suffix != ".npz":
        p = p.with_name(p.name + ".npz")
    arrays: dict[str, object] = {"z": z, "action": action, "episode": episode}
    if target is not None:
        arrays["target"] = target
    if target_groups is not None:
        arrays["target_groups"] = np.array(json.dumps(target_groups))
    if split is not None:
        arrays["split"] = split
    lat = validate(arrays, str(p), strict_dtypes=False)
    out = {"z": lat.z, "action": lat.action, "episode": lat.episode}
    if lat.target is not None:
        out["target"] = lat.target
        out["target_groups"] = np.array(json.dumps(lat.target_groups))
    if lat.split is not None:
        out["split"] = lat.split
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            np.savez(f, **out)
        os.replace(tmp, p)
    finally:
        if tmp.exists():
            tmp.unlink()
    return p


def episode_split(episode: np.ndarray, eval_fraction: float, seed: int) -> np.ndarray:
    """Draw an episode-level fit/evaluation split.

    Args:
        episode: (N,) episode ids (contiguous blocks).
        eval_fraction: fraction of episodes to evaluate on, in (0, 1).
        seed: seed of a ``numpy.random.Generator`` that permutes the episode ids.

    Returns:
        (N,) int8, 0 = fit, 1 = evaluate; constant within each episode, with at least one
        episode on each side.

    Raises:
        ValueError: fewer than two episodes, or a fraction outside (0, 1).
    """
    if not 0.0 < eval_fraction < 1.0:
        raise ValueError(f"split.eval_fraction must be in (0, 1), got {eval_fraction}")
    ids = np.unique(episode)
    if len(ids) < 2:
        raise ValueError(f"an episode-level split needs at least 2 episodes, got {len(ids)}")
    n_eval = int(np.clip(round(eval_fraction * len(ids)), 1, len(ids) - 1))
    perm = np.random.default_rng(seed).permutation(ids)
    return np.isin(episode, perm[:n_eval]).astype(np.int8)


def resolve_split(lat: Latents, eval_fraction: float, seed: int) -> tuple[np.ndarray, dict]:
    """The split the probes use: the file's `split` if present, else :func:`episode_split`.

    Args:
        lat: validated latents.
        eval_fraction: used only when the file has no split.
        seed: used only when the file has no split.

    Returns:
        ``(split, info)``: split (N,) int8 and a protocol record (source, episode and row
        counts, and the drawing parameters when drawn).

    Raises:
        LatentsFileError: the file's split has no fit or no evaluation episode.
    """
    if lat.split is not None:
        split = lat.split
        info: dict = {"source": "file"}
    else:
        split = episode_split(lat.episode, eval_fraction, seed)
        info = {"source": "drawn", "eval_fraction": eval_fraction, "seed": seed}
    fit_eps = np.unique(lat.episode[split == 0])
    eval_eps = np.unique(lat.episode[split == 1])
    if not len(fit_eps) or not len(eval_eps):
        _fail(
            lat.path,
            f"split has {len(fit_eps)} fit and {len(eval_eps)} evaluation episodes; "
            "both must be at least 1",
        )
    info.update(
        fit_episodes=int(len(fit_eps)),
        eval_episodes=int(len(eval_eps)),
        fit_rows=int((split == 0).sum()),
        eval_rows=int((split == 1).sum()),
    )
    return split, info


def episode_positions(episode: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position of each row inside its episode and the length of its episode.

    Args:
        episode: (N,) episode ids in contiguous blocks.

    Returns:
        ``(pos, length)``, both int64 (N,): row i is step ``pos[i]`` of an episode of
        ``length[i]`` rows.
    """
    n = len(episode)
    starts = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
    lengths = np.diff(np.r_[starts, n])
    start_of_row = np.repeat(starts, lengths)
    return np.arange(n) - start_of_row, np.repeat(lengths, lengths)
