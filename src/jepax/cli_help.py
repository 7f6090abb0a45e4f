"""`jepax <command> --help`: every key of the command's schema with its type, default and the
docstring written under its declaration, then the presets.

The docstrings are read from the schema dataclasses' source (a string literal right after a
field is that field's documentation: the convention of every config in jepax), so the help can
never disagree with the code.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import textwrap
import typing
from functools import cache
from pathlib import Path


@cache
def field_docs(cls: type) -> dict[str, str]:
    """{field name: docstring} of a dataclass and its bases (the string after each field)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):
            continue
        body = tree.body[0].body
        for node, nxt in zip(body, body[1:], strict=False):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _type_name(tp) -> str:
    if isinstance(tp, str):
        return tp
    if typing.get_origin(tp) is not None:  # list[str], dict[str, int], X | None
        return str(tp).replace("typing.", "")
    return getattr(tp, "__name__", None) or str(tp)


def _default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return "(required)"


def schema_lines(cls: type, prefix: str = "") -> list[str]:
    """One line per leaf key (nested dataclasses flattened as ``a.b``), then its docstring."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    lines = []
    for f in dataclasses.fields(cls):
        tp = hints.get(f.name, f.type)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(tp):
            lines += schema_lines(tp, key + ".")
            continue
        default = _default(f)
        lines.append(f"  {key} ({_type_name(tp)}, default {default!r})")
        if docs.get(f.name):
            lines += [f"      {x}" for x in textwrap.wrap(docs[f.name], 88)]
    return lines


def command_help(cmd) -> str:
    """The text of `jepax <command> --help` for a `jepax.commands.Command`."""
    command, groups, cls = cmd.name, cmd.groups, cmd.schema()
    doc = inspect.getdoc(cls) or ""
    lines = [f"jepax {command}: {doc.splitlines()[0] if doc else ''}", "", "keys (key=value):"]
    lines += schema_lines(cls)
    conf = Path(__file__).parent / "conf"
    presets = sorted({p.stem for g in groups for p in (conf / g).glob("*.yaml")})
    if presets:
        lines += ["", f"presets (preset=<name>, sets {', '.join(groups)}): {', '.join(presets)}"]
    if command == "collect":
        from jepax.envs.suites import SuiteLoadError, known_suites, suite_named

        single, broken = [], []
        for n in known_suites():  # a suite whose module fails to load must not break --help
            try:
                if suite_named(n).collect_defaults is not None:
                    single.append(n)
            except SuiteLoadError:
                broken.append(n)
        lines += [
            "",
            f"suite={'|'.join(single)} collects a single-task env "
            "(jepax.collect.single_task.LeWMCollectConfig).",
        ]
        if broken:
            lines.append(
                f"not loadable: {', '.join(broken)} (`jepax collect suite=<name>` says why)"
            )
    return "\n".join(lines)
