"""The package's layout: imports run one way, from the command line down to the field, with no
cycle anywhere, function-level imports included."""

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "acouman"

#: Layers from the bottom up: a module may import its own layer and those below, never above.
LAYERS = [
    ("base", ["acouman.errors", "acouman.config", "acouman.array", "acouman.geometry", "acouman.phases",
              "acouman.field", "acouman.models"]),
    ("problems and solvers", ["acouman.problems", "acouman.solvers", "acouman.codegen", "acouman.shaping"]),
    ("control", ["acouman.control"]),
    ("runtime", ["acouman.runtime"]),
    ("simulated rig", ["acouman.simrig"]),
    ("experiments and figures", ["acouman.experiments", "acouman.figures"]),
    ("console", ["acouman.console"]),
    ("command line", ["acouman.cli"]),
]


def _module(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every acouman module ``path`` imports, at module level or inside functions, except under
    ``if TYPE_CHECKING``."""
    mod = _module(path)
    pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    tree = ast.parse(path.read_text())
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip |= {id(n) for b in node.body for n in ast.walk(b)}
    out = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("acouman")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            if not name.startswith("acouman"):
                continue
            # "from . import x" or "from .pkg import module" name modules
            for a in node.names:
                sub = f"{name}.{a.name}"
                out.add(sub if (PKG.parent / sub.replace(".", "/")).with_suffix(".py").exists()
                        or (PKG.parent / sub.replace(".", "/")).is_dir() else name)
    return out


def _graph() -> dict[str, set[str]]:
    return {_module(p): _imports(p) for p in PKG.rglob("*.py")}


def _layer(mod: str) -> int | None:
    best = None
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if mod == p or mod.startswith(p + "."):
                best = i
    return best


def test_every_module_has_a_layer():
    unplaced = sorted(m for m in _graph() if m != "acouman" and _layer(m) is None)
    assert not unplaced, f"modules outside every layer: {unplaced}"


def test_imports_run_one_way():
    bad = []
    for mod, deps in _graph().items():
        if mod == "acouman":  # the top-level package re-exports the public API
            continue
        for d in deps:
            if d != "acouman" and _layer(d) is not None and _layer(d) > _layer(mod):
                bad.append(f"{mod} ({LAYERS[_layer(mod)][0]}) imports {d} ({LAYERS[_layer(d)][0]})")
    assert not bad, "\n".join(sorted(bad))


def test_runtime_never_imports_the_simulated_rig_or_the_experiments():
    bad = [(m, d) for m, deps in _graph().items() if m.startswith("acouman.runtime")
           for d in deps if d.startswith(("acouman.simrig", "acouman.experiments", "acouman.cli", "acouman.figures"))]
    assert not bad


def test_no_import_cycles():
    graph = _graph()

    def owner(name: str) -> str:  # an import of a package counts as an import of its __init__
        return name if name in graph else name.rsplit(".", 1)[0]

    edges = {m: {owner(d) for d in deps if owner(d) in graph and owner(d) != m} for m, deps in graph.items()}
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in edges:
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


@pytest.mark.parametrize("mod", ["acouman.runtime.loop", "acouman.runtime.rig", "acouman.runtime.generators"])
def test_layer_table_is_not_vacuous(mod):
    """The scanner sees the imports it should (a broken scanner would pass every test above)."""
    deps = _graph()[mod]
    assert any(d.startswith("acouman.") for d in deps)
