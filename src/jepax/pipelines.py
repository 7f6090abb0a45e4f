"""The commands whose code differs per suite family, above the environments they drive.

A suite (`jepax.envs.suites.Suite`) says what an environment is: how to make it, its privileged
state, its data policies, its control scenarios and success test, its protocols. Its
``pipeline`` names the family of commands that run it, one of ``PIPELINES``:

    suite = corpus_suite(data)                    # jepax.envs.suites: decided there only
    pipeline_of(suite).control(suite, cfg)        # jepax control on that corpus

- ``single_task``: LeWM's four environments and every env written against
  `jepax.envs.lewm.base.LeWMEnv`: the single-task collector (`jepax.collect.single_task`),
  LeWM's control protocol (`jepax.eval.control.single_task`).
- ``tabletop``: the tiered waypoint-expert collector (`jepax.collect.tabletop`), per-family
  control with z-CEM (`jepax.eval.control.tabletop`).

The split keeps the import direction one way: environments below, the collectors and
evaluation harnesses above them, this module above those, asked by the commands
(`jepax.commands`); each family's demo (`jepax.demo.DEMOS`) is made of those commands, above
them. A new environment of an existing family is one module under `jepax.envs` (README,
"Adding your own environment"); a new family adds a `Pipeline` here or through the entry-point
group ``jepax.pipelines`` of an installed package (with a ``demo(config, suite)`` method, its
`jepax demo`).

A pipeline is its family's one object: besides the commands it carries what the evaluation
asks of the family, its ``probe_protocol`` (`probe.protocol=auto` on its suites' latents) and
its ``report_section`` (the tables its runs fill, `jepax.eval.report.section.Section`);
`family_of` finds it from a suite's name, for the evaluation below this module, which is
handed it (`jepax report`, `jepax probe`) instead of importing it.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from jepax.envs.suites import Suite, suite_named
from jepax.errors import UsageError

if TYPE_CHECKING:
    from jepax.eval.report.section import Section

ENTRY_POINT_GROUP = "jepax.pipelines"


def default_out(kind: str) -> str:
    """``runs/<kind>-<date>-<time>``: where a command writes when ``out=`` is not given."""
    return str(Path("runs") / f"{kind}-{time.strftime('%Y%m%d-%H%M%S')}")


@runtime_checkable
class Pipeline(Protocol):
    """The commands of one suite family; every method takes the suite it runs."""

    name: str
    """The value of `Suite.pipeline` that selects it."""

    # Also, read where present (not required of a pipeline, so an installed one without them
    # still loads): ``probe_protocol: str``, the forecast probe protocol of its suites'
    # latents (``multitask`` | ``singletask``, `jepax.eval.probes.config`), and
    # ``report_section``, the `jepax.eval.report.section.Section` its runs fill (None or
    # absent: `jepax report` refuses its runs, naming them).

    def config(self, command: str) -> tuple[str, tuple[str, ...]] | None:
        """(primary Hydra config, groups ``preset=`` selects) of `command` in this family, or
        None for the command's own (`jepax.commands.Command.config`)."""
        ...

    def collect(self, suite: Suite, cfg: Any) -> Path:
        """`jepax collect` from its composed config; returns the corpus directory."""
        ...

    def collect_settings(self, suite: Suite, cfg: Any) -> dict:
        """The settings `collect` would record as its plan (``jepax.data.plan.plan_of``), so a
        finished corpus is reused only by the plan that made it (optional: without it a
        finished corpus is reused unchecked)."""
        ...

    def control(self, suite: Suite, cfg: Any) -> Path:
        """`jepax control` from its composed config; returns control.json."""
        ...

    def replay(
        self,
        suite: Suite,
        result: dict,
        scenario: Any,
        corpus: Path,
        manifest: dict,
        planner: Any,
        history: int,
        receding: int,
    ) -> tuple[dict, np.ndarray]:
        """Re-run one scenario (`jepax.envs.scenarios.Scenario`) of a control result in a fresh
        env with `planner`; returns its outcome record (with frames) and the goal frame
        (S, S, 3) (`jepax stats rollouts=`, `jepax.eval.control.paired`)."""
        ...


def _structured(schema: type, cfg: Any):
    from omegaconf import OmegaConf

    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(schema), cfg))


def _control(c: Any, run: Callable[[Any], Path], protocol: str = "") -> Path:
    """`jepax control` around a family's harness `run` (its control config `c` -> control.json):
    the corpus is required, the output directory defaults, one line before and after."""
    if not c.data:
        raise UsageError("jepax control needs data=<corpus dir>")
    c.out = c.out or default_out(f"control-{c.planner.name}")
    print(
        f"jepax control{protocol}: planner={c.planner.name} preset={c.preset} run={c.run} "
        f"-> {c.out}"
    )
    path = run(c)
    print(f"control results written to {path}")
    return path


class SingleTaskPipeline:
    """Collect and control (LeWM's protocol) of the single-task suites."""

    name = "single_task"
    probe_protocol = "singletask"
    """`probe.protocol=auto` on its suites' latents."""
    CONFIGS = {
        "collect": ("collect_single_task", ("collect_single_task",)),
        "control": ("control_single_task", ("search", "control_single_task")),
    }
    """The Hydra configs of the single-task collector and control protocol."""

    def config(self, command: str) -> tuple[str, tuple[str, ...]] | None:
        return self.CONFIGS.get(command)

    @property
    def report_section(self) -> Section:
        """Tables 1-2, a row per environment (`jepax.eval.report.singletask`)."""
        from jepax.eval.report.singletask import SECTION

        return SECTION

    def collect_settings(self, suite: Suite, cfg: Any) -> dict:
        """The settings `collect` records as the corpus's plan (`jepax.data.plan`)."""
        from jepax.collect.single_task import LeWMCollectConfig, resolved

        c = _structured(LeWMCollectConfig, cfg)
        c.out = c.out or default_out(f"corpus-{c.suite}")
        return dict(resolved(c, suite).__dict__)

    def collect(self, suite: Suite, cfg: Any) -> Path:
        from jepax.collect.single_task import LeWMCollectConfig, collect_lewm

        c = _structured(LeWMCollectConfig, cfg)
        c.out = c.out or default_out(f"corpus-{c.suite}")
        print(f"jepax collect: suite={c.suite} preset={c.preset} -> {c.out}")
        collect_lewm(c, suite)
        print(f"corpus written to {c.out} (manifest: {Path(c.out) / 'manifest.json'})")
        return Path(c.out)

    def control(self, suite: Suite, cfg: Any) -> Path:
        from jepax.eval.control.single_task import LeWMControlConfig, run_lewm_control

        c = _structured(LeWMControlConfig, cfg)
        return _control(c, lambda c: run_lewm_control(c, suite), " (LeWM protocol)")

    def replay(self, suite, result, scenario, corpus, manifest, planner, history, receding):
        from jepax.eval.control.mpc import ScenarioRows
        from jepax.eval.control.single_task import run_lewm_scenario

        seed = result["protocol"]["scenarios"]["seed"]
        env = suite.make_env(manifest["image_size"], seed=seed)
        rows = ScenarioRows(corpus, manifest, scenario, history)
        try:
            rec = run_lewm_scenario(
                scenario, rows, env, planner, history, receding, record=True, reset_seed=seed
            )
        finally:
            env.close()
        return rec, rows.goal_frame


class TabletopPipeline:
    """Collect (tiered experts, calibration) and control (per family, z-CEM) of the
    multi-task tabletop suite."""

    name = "tabletop"
    probe_protocol = "multitask"
    """`probe.protocol=auto` on its suites' latents."""

    def config(self, command: str) -> tuple[str, tuple[str, ...]] | None:
        return None  # the commands' own configs (jepax.commands)

    @property
    def report_section(self) -> Section:
        """Tables 4-5, per family, and the control ladder (`jepax.eval.report.multitask`)."""
        from jepax.eval.report.multitask import SECTION

        return SECTION

    def collect_settings(self, suite: Suite, cfg: Any) -> dict:
        """The settings `collect` records as the corpus's plan (`jepax.data.plan`)."""
        import dataclasses

        from jepax.collect.config import CollectConfig
        from jepax.envs.tabletop.tasks import known_configs

        c = _structured(CollectConfig, cfg)
        c.configs = known_configs(c.configs)
        return dataclasses.asdict(c)

    def collect(self, suite: Suite, cfg: Any) -> Path:
        from jepax.collect.config import CollectConfig
        from jepax.collect.tabletop import collect
        from jepax.envs.tabletop.tasks import known_configs

        c = _structured(CollectConfig, cfg)
        c.configs = known_configs(c.configs)
        c.out = c.out or default_out("corpus")
        print(f"jepax collect: preset={c.preset} -> {c.out}")
        try:
            collect(c)
        except ValueError as e:  # a bad tier, stage or split: nothing was written
            raise UsageError(f"jepax collect: {e}") from None
        if c.stage in ("all", "merge"):
            print(f"corpus written to {c.out} (manifest: {Path(c.out) / 'manifest.json'})")
        return Path(c.out)

    def control(self, suite: Suite, cfg: Any) -> Path:
        from jepax.eval.control.config import ControlConfig
        from jepax.eval.control.tabletop import run_control

        return _control(_structured(ControlConfig, cfg), run_control)

    def replay(self, suite, result, scenario, corpus, manifest, planner, history, receding):
        from jepax.envs.tabletop.env import TabletopEnv
        from jepax.envs.tabletop.tasks import get_config
        from jepax.eval.control.tabletop import TabletopScenarioRows, run_scenario

        # the corpus's camera, and the result's protocol and success reading: a re-run must
        # see the frames and apply the test the recorded run did
        env = TabletopEnv(
            get_config(scenario.config).asset_names,
            manifest["image_size"],
            camera=manifest.get("camera", "front"),
        )
        p = result["protocol"]
        data = TabletopScenarioRows(corpus, manifest, scenario, history)
        try:
            rec = run_scenario(
                scenario,
                data,
                env,
                planner,
                history,
                receding,
                record=True,
                protocol=(p.get("scenarios") or {}).get("protocol", "subtask"),
                success_at=p.get("success_at", "end"),
            )
        finally:
            env.close()
        return rec, data.goal_frame


@functools.cache
def pipelines() -> dict[str, Pipeline]:
    """name -> Pipeline: the two built in, then those of the ``jepax.pipelines`` entry points."""
    from importlib.metadata import entry_points

    out: dict[str, Pipeline] = {p.name: p for p in (SingleTaskPipeline(), TabletopPipeline())}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        p = ep.load()
        if not isinstance(p, Pipeline):
            raise TypeError(f"entry point {ep.name}: {p!r} does not implement Pipeline")
        if p.name in out:
            raise ValueError(f"entry point {ep.name}: a pipeline named {p.name!r} exists")
        out[p.name] = p
    return out


def pipeline_of(suite: Suite) -> Pipeline:
    """The pipeline that runs `suite`'s commands (its `Suite.pipeline`)."""
    known = pipelines()
    if suite.pipeline not in known:
        raise UsageError(
            f"suite {suite.name!r} names pipeline {suite.pipeline!r}; pipelines: {', '.join(known)}"
        )
    return known[suite.pipeline]


def family_of(name: str) -> Pipeline:
    """The family of the suite named `name`: its pipeline (`pipeline_of`), which carries its
    ``report_section`` and ``probe_protocol``; an unknown suite is one line naming the known."""
    return pipeline_of(suite_named(name))


def probe_protocol_of(name: str) -> str:
    """The forecast probe protocol of the family of the suite named `name` (what
    ``probe.protocol=auto`` resolves to on its latents); multitask where the family names none."""
    return getattr(family_of(name), "probe_protocol", "multitask")
