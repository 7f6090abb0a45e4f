"""The import direction: every import in the package, at module level or inside a function,
runs from a higher layer to a lower one (the layers listed below, lowest first)."""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "jepax"

FLOORS = {
    # lowest first; a module may import its own floor and the ones below it
    "foundations": ("errors", "signals", "locks", "atomic", "dirkind", "stats"),
    "environments and data": ("state", "data", "stages", "envs", "collect", "identity", "curves"),
    "models and objectives": ("models", "objectives", "testing"),
    "training": ("train", "show"),
    "planning and evaluation": ("plan", "eval"),
    "commands": ("pipelines", "commands", "experiment", "demo", "sweep"),
    "command line": ("cli_help", "cli"),
}
LAYERS = list(FLOORS.values())
LAYER = {name: i for i, names in enumerate(LAYERS) for name in names}


def _top(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "jepax" and len(parts) > 1 else None


def _imports(path: Path):
    rel = path.relative_to(SRC.parent).with_suffix("")
    package = ".".join(rel.parts[:-1] if rel.name != "__init__" else rel.parts[:-1])
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield node.lineno, [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                yield node.lineno, [".".join([*base, node.module or ""]).rstrip(".")]
            elif node.module:
                yield node.lineno, [node.module]


def test_every_top_level_module_has_a_layer():
    tops = {p.stem if p.is_file() else p.name for p in SRC.iterdir()}
    tops = {t for t in tops if not t.startswith("_") and t != "conf" and "." not in t}
    assert tops <= set(LAYER), sorted(tops - set(LAYER))


def test_no_import_runs_up_a_layer():
    up = []
    for path in sorted(SRC.rglob("*.py")):
        here = _top("jepax." + ".".join(path.relative_to(SRC).with_suffix("").parts))
        if here not in LAYER:
            continue  # jepax/__init__.py
        for line, modules in _imports(path):
            for m in modules:
                there = _top(m)
                if there in LAYER and LAYER[there] > LAYER[here]:
                    up.append(f"{path.relative_to(SRC)}:{line} imports {m}")
    assert not up, "\n".join(up)


def _module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    return ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)


def _import_graph() -> dict[str, set[str]]:
    """Module -> the jepax modules its module-level imports load (what runs at import time)."""
    paths = {_module_name(p): p for p in SRC.rglob("*.py")}

    def known(m: str) -> str | None:
        while m and m not in paths:
            m = m.rpartition(".")[0]
        return m or None

    graph = {}
    for name, path in paths.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        targets = set()
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.Import):
                targets |= {known(a.name) for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = package.split(".")
                    base = ".".join([*parts[: len(parts) - node.level + 1], base]).rstrip(".")
                for a in node.names:  # `from jepax.train import config` loads the submodule
                    sub = f"{base}.{a.name}"
                    targets.add(sub if sub in paths else known(base))
        graph[name] = {t for t in targets if t is not None and t != name}
    return graph


def test_no_import_cycle():
    """No module is imported, at module level, by one it imports (directly or not): a cycle
    fails or half-initialises at import, depending on which side is imported first."""
    graph, state, cycles = _import_graph(), {}, []

    def visit(module: str, path: list[str]) -> None:
        state[module] = "open"
        for dep in sorted(graph[module]):
            if state.get(dep) == "open":
                cycles.append(" -> ".join([*path[path.index(dep) :], dep]))
            elif dep not in state:
                visit(dep, [*path, dep])
        state[module] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert not cycles, "\n".join(cycles)


def test_the_train_package_is_one_layer():
    """Every submodule of `jepax.train` is at the train layer, so the layer rule holds for each."""
    subs = sorted(p for p in (SRC / "train").glob("*.py"))
    assert len(subs) > 1
    here = {_top(_module_name(p)) for p in subs}
    assert here == {"train"}, here
