"""The environment seam: what a suite provides (``Suite``), and the one place that decides which
suite a corpus, a config or a control record belongs to.

A *suite* is one kind of environment the pipeline collects from, trains on, probes, plans in
and reports: the multi-task tabletop suite (`jepax.envs.tabletop.suite`), each of LeWM's four
single-task environments (`jepax.envs.lewm`), or your own (README, "Adding your own
environment"). Every command asks the suite object; none reads the manifest's ``suite`` key or
branches on a suite's name itself:

    suite = suite_of(open_corpus(path))      # the manifest's `suite`, decided here
    env = suite.make_env(image_size=64, seed=0)
    suite.report_section                     # "multitask" | "singletask"
    suite.pipeline                           # its commands: jepax.pipelines

Registration is discovery: every module or package directly under `jepax.envs` that defines
``JEPAX_SUITES`` (an iterable of Suite objects) contributes them, and so does every entry point
of the group ``jepax.suites`` of an installed package (the object it names: a Suite or an
iterable of them). Adding an environment is adding one module; no other file names it.

Shapes: S image side, A native action width, K = `jepax.state.schema.NUM_SLOTS` object slots,
G = `GEOM_DIM`, R rows of an episode, D the length of a restore vector (`sim_state`).
"""

from __future__ import annotations

import functools
import importlib
import inspect
import pkgutil
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

DEFAULT_SUITE = "tabletop"
"""The suite of a manifest without a ``suite`` key (corpora collected before the key existed)
and of a control record without ``protocol.suite`` (the tabletop harness writes none)."""
ENTRY_POINT_GROUP = "jepax.suites"
FIRST = ("tabletop", "lewm")
"""Discovery order of the built-in modules, so `known_suites()` lists them first (the error
messages and help name suites in this order); other modules follow by name."""


class UnknownSuiteError(LookupError):
    """A suite name no registered suite has; the message names the known ones."""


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
    report_section: str
    """Which report tables the suite's runs fill: ``multitask`` (Tables 4-5: per-family
    control, manipulated-object decoding) or ``singletask`` (Tables 1-2: one row per env)."""
    probe_protocol: str
    """`probe.protocol=auto` on the suite's latents: ``multitask`` | ``singletask``
    (`jepax.eval.probes.forecast`)."""
    action_dim: int
    """A: width of one env action in [-1, 1]."""
    policies: tuple[str, ...]
    """Data policies / experts the collector accepts (`collect_defaults.policy` among them)."""
    collect_defaults: CollectDefaults | None
    """Defaults of the single-task collector, None where the suite plans its own collection
    (tabletop: tiers per configuration, conf/collect)."""
    control_defaults: ControlDefaults

    def make_env(self, image_size: int = 64, seed: int = 0, config: str | None = None) -> Any:
        """A live env rendering (S, S, 3) uint8 frames; `config` names a configuration where
        the suite has several (tabletop), else it is ignored."""
        ...

    def record(self, env: Any) -> dict[str, np.ndarray]:
        """A snapshot of `env`'s current state, what `privileged` maps (1-D float arrays)."""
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


def _contributions(obj: Any, where: str) -> list[Suite]:
    """The suites a module's JEPAX_SUITES (or an entry point) contributes, each checked."""
    items = [obj] if not _missing(obj) else list(obj)
    for s in items:
        if _missing(s):
            raise TypeError(
                f"{where}: {s!r} does not implement jepax.envs.suites.Suite (missing "
                f"{', '.join(_missing(s))})"
            )
    return items


def _discover() -> Iterable[tuple[str, Any]]:
    """(where, contribution) of every module under jepax.envs and every entry point."""
    import jepax.envs

    names = sorted(
        (m.name for m in pkgutil.iter_modules(jepax.envs.__path__)),
        key=lambda n: (FIRST.index(n) if n in FIRST else len(FIRST), n),
    )
    for name in names:
        module = importlib.import_module(f"jepax.envs.{name}")
        if hasattr(module, "JEPAX_SUITES"):
            yield module.__name__, module.JEPAX_SUITES
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        yield f"entry point {ep.name}", ep.load()


@functools.cache
def registry() -> dict[str, Suite]:
    """name -> Suite of every registered suite, in discovery order."""
    out: dict[str, Suite] = {}
    for where, contribution in _discover():
        for s in _contributions(contribution, where):
            if s.name in out:
                raise ValueError(f"{where}: a suite named {s.name!r} is already registered")
            out[s.name] = s
    return out


def known_suites() -> tuple[str, ...]:
    return tuple(registry())


def suite_named(name: str) -> Suite:
    """The registered suite `name`, or UnknownSuiteError naming the known ones."""
    suites = registry()
    if name not in suites:
        raise UnknownSuiteError(f"unknown suite {name!r}; suites: {', '.join(suites)}")
    return suites[name]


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
