"""Stop signals as an exception, so every command stops the same way under SIGTERM or SIGINT.

A cluster's preemption (SIGTERM) or Ctrl-C (SIGINT) raises ``Interrupted`` in the main
process. It is a ``BaseException`` so that no ``except Exception`` swallows it; ``with`` blocks
release their locks and temporary files on the way out, and the CLI exits with 128 + the signal
number, the shell's convention, so a scheduler sees a stopped job, never a success. Whatever is
on disk at that point is what an exact resume needs: shards and checkpoints are written under a
temporary name and renamed, and training resumes from its last checkpoint (``ckpt/last.ckpt``,
written at every epoch end and at the last step) to the same weights as an uninterrupted run.
"""

from __future__ import annotations

import os
import signal


class Interrupted(BaseException):
    """The process received a stop signal (``signum``)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


_OWNER: int | None = None
received: int | None = None
"""The stop signal this process received, if any. The handler raises at once, but an exception
raised asynchronously can land in a finalizer, where Python only prints it; so long loops also
call `check()` at safe points (every training batch, every pipeline stage) and the CLI exits
non-zero whenever a signal was received."""


def _handler(signum, frame):
    global received
    if os.getpid() != _OWNER:  # a forked DataLoader worker: the usual behaviour
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)
        return
    received = signum
    raise Interrupted(signum)


def check() -> None:
    """Raise `Interrupted` if a stop signal was received (a safe point of a long loop)."""
    if received is not None:
        raise Interrupted(received)


def install() -> dict:
    """Route SIGTERM and SIGINT of this (main) process to ``Interrupted``; returns the previous
    handlers for `restore`. Lightning's own SIGTERM notifier, registered during ``fit``, calls
    this handler after its own."""
    global _OWNER
    _OWNER = os.getpid()
    previous = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    for s in previous:
        signal.signal(s, _handler)
    return previous


def restore(previous: dict) -> None:
    """Put back the handlers `install` replaced (jepax called from a library or a test)."""
    for s, h in previous.items():
        signal.signal(s, h if h is not None else signal.SIG_DFL)
