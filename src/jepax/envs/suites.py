"""The environment seam: what a suite provides (``Suite``), the registry of suites, and the one
place that decides which suite a corpus, a config or a control record belongs to.

A *suite* is one kind of environment the pipeline collects from, trains on, probes, plans in
and reports: the multi-task tabletop suite (`jepax.envs.tabletop.suite`), each of LeWM's four
single-task environments (`jepax.envs.lewm`), another single-task environment of this package
(`jepax.envs.single_task`), or your own (README, "Adding your own environment"). Every command
asks the suite object; none reads the manifest's ``suite`` key or branches on a suite's name
itself:

    suite = suite_of(open_corpus(path))      # the manifest's `suite`, decided here
    env = suite.make_env(image_size=64, seed=0)
    suite.pipeline                           # its family: jepax.pipelines (commands, probe
                                             # protocol, report section)

Registration is explicit and lazy: a suite is a name and a ``"module:attribute"`` target, the
attribute a Suite or an iterable of Suites (a module's ``JEPAX_SUITES``) among which the one of
that name is taken. The targets are `REGISTRY` (this package's suites, in the order
`known_suites()` lists them), then every entry point of the group ``jepax.suites`` of an
installed package (its name is the suite's name, its value the target:
``myenv = "mypkg.myenv:SUITE"``). A target's module is imported only when its suite is asked
for (`suite_named`), so listing suites imports no env module, and a module that fails to import
breaks only its own suite: asking for it raises `SuiteLoadError`, one line naming the module
and its exception.

Shapes: S image side, A native action width, K = `jepax.state.schema.NUM_SLOTS` object slots,
G = `GEOM_DIM`, R rows of an episode, D the length of a restore vector (`sim_state`).
"""

from __future__ import annotations

import functools
import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

DEFAULT_SUITE = "tabletop"
"""The suite of a manifest without a ``suite`` key (corpora collected before the key existed)
and of a control record without ``protocol.suite`` (the tabletop harness writes none)."""
ENTRY_POINT_GROUP = "jepax.suites"
"""Entry-point group of installed packages' suites: name = suite name, value = its target."""
REGISTRY: dict[str, str] = {
    "tabletop": "jepax.envs.tabletop:JEPAX_SUITES",
    "pusht": "jepax.envs.lewm:JEPAX_SUITES",
    "tworoom": "jepax.envs.lewm:JEPAX_SUITES",
    "cube": "jepax.envs.lewm:JEPAX_SUITES",
    "reacher": "jepax.envs.lewm:JEPAX_SUITES",
    "pusher": "jepax.envs.pusher:JEPAX_SUITES",
}
"""name -> "module:attribute" of this package's suites, in the order `known_suites()` (and so
the error messages and help) lists them; entry points follow."""


class UnknownSuiteError(LookupError):
    """A suite name no registered suite has; the message names the known ones."""


class SuiteLoadError(UnknownSuiteError):
    """A registered suite that cannot be loaded (its module fails to import, its target is not
    a Suite); one line naming the module and the exception. An UnknownSuiteError, so whatever
    reports an unusable suite name reports this too."""


@dataclass(frozen=True)
class CollectDefaults:
    """How `jepax collect suite=<name>` collects when the command line does not say."""

    policy: str
    """Collection policy (one of the suite's `policies`)."""
    noise: float
    """Std of the Gaussian noise added to an expert's actions, in action units ([-1, 1])."""
    episode_steps: int
    """Env steps per episode at most."""
    stop_on_success: bool
    """End an episode at the first success instead of drawing a new goal (`next_goal`)."""


@dataclass(frozen=True)
class ControlDefaults:
    """How trained runs of the suite are evaluated in closed loop by `jepax demo` / `sweep`."""

    planner: str
    """`planner=` of a trained run's `jepax control` (cem | zcem)."""
    action_prior: bool
    """The planner samples through an action prior (`jepax train-action-prior`) trained on the
    same corpus first."""


@runtime_checkable
class Suite(Protocol):
    """What a suite provides to every command (see the module docstring).

    The members come in the groups of the pipeline: the env and its privileged state
    (collection, planning), the data policies, the control scenarios and success test, and the
    probe / control / report protocols. The commands whose code differs per suite family
    (collect, control, demo, re-running a scenario) live above the environments, in the
    `jepax.pipelines.Pipeline` that `pipeline` names.
    """

    name: str
    """The manifest's ``suite`` value and the ``suite=`` of the command line."""
    pipeline: str
    """Which `jepax.pipelines.Pipeline` runs its commands: ``single_task`` | ``tabletop``."""
    label: str
    """How reports name the suite (``Two-Room``)."""
    report_order: int
    """Rows of the report's tables sort by (report_order, name)."""
    action_dim: int
    """A: width of one env action in [-1, 1]."""
    policies: tuple[str, ...]
    """Data policies / experts the collector accepts (`collect_defaults.policy` among them)."""
    collect_defaults: CollectDefaults | None
    """Defaults of the single-task collector, None where the suite plans its own collection
    (tabletop: tiers per configuration, conf/collect)."""
    control_defaults: ControlDefaults
    seed_key: int | None
    """Keys the episode seeds of the single-task collector (`jepax.collect.single_task.
    episode_seed`); None where `collect_defaults` is None."""
    corpus_config: str | None
    """Configuration label of the single-task collector's corpora (the manifest's
    `configs`); None where `collect_defaults` is None."""
    corpus_group: str | None
    """Group label of those corpora (the shards' `group`); None where `collect_defaults` is
    None."""

    def make_env(self, image_size: int = 64, seed: int = 0, config: str | None = None) -> Any:
        """A live env rendering (S, S, 3) uint8 frames; `config` names a configuration where
        the suite has several (tabletop), else it is ignored."""
        ...

    def record(self, env: Any) -> dict[str, np.ndarray]:
        """A snapshot of `env`'s current state (name -> array, copies), what `privileged`
        maps."""
        ...

    def privileged(self, states: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        """The unified interface (`jepax.state.schema`) of R recorded states (`record` each).

        Returns:
            obj_pos (R, K, 3), obj_rot (R, K, 9) row-major, ee_pos (R, 3), ee_rot (R, 9),
            ee_open (R, 1), slot_mask (K,) bool, obj_geom (K, G), obj_extent (K, 3) half-sizes,
            and the restore columns qpos, qvel, sim_state (R, ...).
        """
        ...

    def sample_scenarios(
        self, corpus: Path, manifest: dict, settings: Any, accept: Callable | None = None
    ) -> list:
        """The control scenarios (`jepax.envs.scenarios.Scenario`) of a corpus, a
        function of the corpus and `settings` (the control config's ``scenarios``) alone, so
        every method gets the same ones; `accept(scenario) -> bool` rejects candidates."""
        ...

    def success(self, env: Any, **scenario: Any) -> bool:
        """The success test of a scenario on `env`'s current state (single-task envs: their
        own predicate against the goal `env.set_goal` set; tabletop: the family predicate of
        `scenario` = config, task, family on the env's logged trajectory)."""
        ...


def _members() -> tuple[str, ...]:
    """The names the Suite protocol requires (its annotated attributes and its methods)."""
    methods = [k for k, v in vars(Suite).items() if callable(v) and not k.startswith("_")]
    return (*Suite.__annotations__, *methods)


def _missing(obj: Any) -> list[str]:
    # getattr_static: a lazy property (an env class imported on first use) is not evaluated
    return [m for m in _members() if inspect.getattr_static(obj, m, _ABSENT) is _ABSENT]


_ABSENT = object()


def _one_line(e: BaseException) -> str:
    return f"{type(e).__name__}: {' '.join(str(e).split())}"


@functools.cache
def _entry_points() -> tuple[tuple[str, str, str], ...]:
    """(suite name, target, distribution) of every entry point of `ENTRY_POINT_GROUP`, read
    from the installed packages' metadata (nothing is imported)."""
    from importlib.metadata import entry_points

    return tuple(
        (ep.name, ep.value, getattr(ep.dist, "name", None) or "?")
        for ep in entry_points(group=ENTRY_POINT_GROUP)
    )


def targets() -> dict[str, str]:
    """name -> "module:attribute" of every registered suite: `REGISTRY`, then the entry
    points (one whose name `REGISTRY` has, or another entry point has, is a conflict that
    `suite_named` reports for that name only)."""
    out = dict(REGISTRY)
    for name, target, _ in _entry_points():
        out.setdefault(name, target)
    return out


def known_suites() -> tuple[str, ...]:
    """The names of the registered suites, `REGISTRY`'s first; imports no env module."""
    return tuple(targets())


@functools.cache
def _load(name: str, target: str) -> Suite:
    """The suite `name` of `target` ("module:attribute"), checked; cached once loaded (a
    failure is not: asking again imports again)."""
    module_name, _, attr = target.partition(":")
    where = f"suite {name!r} ({target})"
    if not module_name or not attr:
        raise SuiteLoadError(f"{where}: a target is 'module:attribute'")
    try:
        module = importlib.import_module(module_name)
    except Exception as e:  # any fault of the module's import breaks only this suite
        raise SuiteLoadError(
            f"{where}: module {module_name} failed to import: {_one_line(e)}"
        ) from e
    obj = getattr(module, attr, _ABSENT)
    if obj is _ABSENT:
        raise SuiteLoadError(f"{where}: module {module_name} has no attribute {attr!r}")
    if not _missing(obj):
        candidates = [obj]
    else:
        try:
            candidates = list(obj)
        except TypeError:
            raise SuiteLoadError(
                f"{where} is neither a jepax.envs.suites.Suite (missing "
                f"{', '.join(_missing(obj))}) nor an iterable of them"
            ) from None
    named = [s for s in candidates if getattr(s, "name", None) == name]
    if not named:
        names = [getattr(s, "name", repr(s)) for s in candidates]
        raise SuiteLoadError(f"{where} has no suite named {name!r} (it has {', '.join(names)})")
    suite = named[0]
    if _missing(suite):
        raise SuiteLoadError(
            f"{where}: {suite!r} does not implement jepax.envs.suites.Suite (missing "
            f"{', '.join(_missing(suite))})"
        )
    return suite


def suite_named(name: str) -> Suite:
    """The registered suite `name` (its module imported now, once).

    Raises:
        UnknownSuiteError: no suite has that name; the message names the known ones.
        SuiteLoadError: its module fails to import or its target is not a Suite, or more than
            one registration claims the name (each named).
    """
    known = targets()
    if name not in known:
        raise UnknownSuiteError(f"unknown suite {name!r}; suites: {', '.join(known)}")
    claims = [f"jepax.envs.suites.REGISTRY ({REGISTRY[name]})"] if name in REGISTRY else []
    claims += [f"entry point of {dist} ({t})" for n, t, dist in _entry_points() if n == name]
    if len(claims) > 1:
        raise SuiteLoadError(f"suite {name!r} is registered more than once: {'; '.join(claims)}")
    return _load(name, known[name])


def suite_name(manifest: dict) -> str:
    """The manifest's suite name (`DEFAULT_SUITE` when it has none), unchecked: for records
    that only repeat it (the corpus fingerprint, `jepax show`)."""
    return manifest.get("suite", DEFAULT_SUITE)


def suite_of(manifest: dict) -> Suite:
    """The suite a corpus was collected in (its manifest's ``suite``)."""
    return suite_named(suite_name(manifest))


def corpus_suite_name(data: str | Path | None) -> str | None:
    """The suite name of the corpus in directory `data`, None without a readable manifest
    (the command that opens the corpus reports a missing or bad one itself)."""
    import json

    if not data:
        return None
    try:
        return suite_name(json.loads((Path(data) / "manifest.json").read_text()))
    except (OSError, ValueError):
        return None


def corpus_suite(data: str | Path | None) -> Suite:
    """The suite of the corpus in `data`; the default suite without a readable manifest."""
    return suite_named(corpus_suite_name(data) or DEFAULT_SUITE)


def record_suite(control: dict | None) -> Suite:
    """The suite a control.json was evaluated in (its ``protocol.suite``)."""
    name = ((control or {}).get("protocol") or {}).get("suite") or DEFAULT_SUITE
    return suite_named(name)
