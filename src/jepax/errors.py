"""The exceptions library code raises for anticipated faults; only ``jepax.cli.main`` turns them
into exit codes.

A user of jepax as a library (a notebook, a cluster launcher) catches these like any exception;
the command line prints their message as one line, prefixed by the command when the message does
not name it already, and exits 1. Faults with a richer type of their own (``CorpusError``,
``RunMismatchError``, ``LockedError``, ...) keep it; these two cover the rest.
"""

from __future__ import annotations


class UsageError(ValueError):
    """What was asked cannot be done as asked: a missing or unknown key, a value out of range,
    a directory or file of the wrong kind. The message names what was expected."""


class JobFailedError(RuntimeError):
    """A job of a pipeline run side by side (``jepax.stages.Stages.parallel``) failed or died;
    what it wrote is kept and the same command resumes it."""
