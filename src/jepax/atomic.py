"""Files written whole or not at all, safe when several processes write the same name at once.

A file is written under a temporary name that is unique to the writing process and call (pid and
a random suffix, in the destination's directory so the rename stays on one filesystem), then
renamed onto its final name with ``os.replace``, which is atomic on POSIX. Two writers of the same
cache entry therefore never share a temporary file; whichever renames last wins, and a reader
sees either no file or a whole one. A writer that dies leaves only its own ``.tmp-*`` file.

    with atomic_path(dest) as tmp:   # tmp: a unique sibling of dest
        np.savez(tmp, ...)           # on success tmp replaces dest; on an exception it is removed
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path


def temp_sibling(path: str | Path) -> Path:
    """A temporary name beside ``path``, unique to this process and call, ending like it.

    The suffix is kept last (``x.npz`` -> ``.x.tmp-<pid>-<hex>.npz``) because some writers
    (``np.savez``, imageio) choose their format from it, and the leading dot hides it.
    """
    path = Path(path)
    tag = f"tmp-{os.getpid()}-{secrets.token_hex(4)}"
    return path.with_name(f".{path.stem}.{tag}{path.suffix}")


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a unique temporary sibling of ``path``; rename it onto ``path`` when the block ends
    without an exception, remove it otherwise (the destination, if any, is left untouched)."""
    path = Path(path)
    tmp = temp_sibling(path)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def cache_dir(*parts: str) -> Path:
    """A directory under the user cache (``$JEPAX_CACHE``, default ``~/.cache/jepax``), created
    if missing. Entries in it must be written with ``atomic_path``: it is shared by every jepax
    process on the machine."""
    root = Path(os.environ.get("JEPAX_CACHE") or Path.home() / ".cache" / "jepax")
    d = root.joinpath(*parts)
    d.mkdir(parents=True, exist_ok=True)
    return d
