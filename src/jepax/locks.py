"""One writer per directory: a lock file naming its owner (pid, host, command, start time).

Every command that writes a corpus, a run or an experiment directory holds ``DirLock(dir)``
while it writes. A second process on the same directory refuses at once, naming the owner; a
lock left by a process that no longer exists on this host (kill -9, a crash, a preempted job)
is taken over with a message. Locks of other hosts cannot be checked for liveness, so they are
never taken over silently: the message says which file to remove once that job is gone.

Cluster array jobs that write disjoint shards of one corpus take per-part locks
(``name="collect-3of64"``), so they run side by side while two copies of one part cannot.
"""

from __future__ import annotations

import json
import os
import socket
import sys
import time
from pathlib import Path


class LockedError(RuntimeError):
    """The directory is being written by another live process."""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by another user
        return True
    return True


class DirLock:
    """``with DirLock(path, name): ...`` holds ``path/.jepax-<name>.lock`` for the block.

    Re-entrant within one process (a demo's stages lock directories their parent already
    holds), released on exit, including on an exception or a stop signal.
    """

    _held: dict[Path, int] = {}  # lock file -> depth, for this process

    def __init__(self, path: str | Path, name: str = "write"):
        self.dir = Path(path)
        self.file = self.dir / f".jepax-{name}.lock"

    def _owner(self) -> dict:
        try:
            return json.loads(self.file.read_text())
        except (OSError, ValueError):
            return {}

    def acquire(self) -> None:
        key = self.file.resolve()
        if DirLock._held.get(key):
            DirLock._held[key] += 1
            return
        self.dir.mkdir(parents=True, exist_ok=True)
        me = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "command": " ".join(sys.argv[:1] + sys.argv[1:6]),
            "since": time.strftime("%Y-%m-%dT%H:%M:%S"),
        }
        for _ in range(2):
            try:
                fd = os.open(self.file, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                owner = self._owner()
                pid, host = owner.get("pid"), owner.get("host")
                if host == me["host"] and isinstance(pid, int) and not _alive(pid):
                    print(
                        f"jepax: taking over the stale lock {self.file} of pid {pid} "
                        f"(no longer running; started {owner.get('since')})",
                        file=sys.stderr,
                        flush=True,
                    )
                    self.file.unlink(missing_ok=True)
                    continue
                if host == me["host"] and pid == me["pid"]:  # a lock of ours not in _held
                    self.file.unlink(missing_ok=True)
                    continue
                raise LockedError(
                    f"{self.dir} is being written by pid {pid} on {host} since "
                    f"{owner.get('since')} ({owner.get('command')}); wait for it, use another "
                    f"out=, or remove {self.file} if that process is gone"
                ) from None
            with os.fdopen(fd, "w") as f:
                json.dump(me, f)
            DirLock._held[key] = 1
            return
        raise LockedError(f"{self.file}: could not take the lock")

    def release(self) -> None:
        key = self.file.resolve()
        depth = DirLock._held.get(key, 0)
        if depth > 1:
            DirLock._held[key] = depth - 1
            return
        DirLock._held.pop(key, None)
        if self._owner().get("pid") == os.getpid():
            self.file.unlink(missing_ok=True)

    def __enter__(self) -> DirLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()
