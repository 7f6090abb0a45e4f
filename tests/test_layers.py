"""The import direction: every import in the package, at module level or inside a function,
runs from a higher layer to a lower one (the layers listed below, lowest first)."""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "jepax"

LAYERS = [
    # lowest first; a module may import its own layer and the ones before it
    ("errors", "signals", "locks", "atomic", "dirkind", "curves", "state"),
    ("data", "stages"),
    ("models", "objectives", "testing"),
    ("envs",),
    ("collect", "identity"),
    ("train", "show"),
    ("plan",),
    ("eval",),
    ("pipelines",),
    ("commands",),
    ("experiment",),
    ("demo", "sweep"),
    ("cli_help",),
    ("cli",),
]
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
