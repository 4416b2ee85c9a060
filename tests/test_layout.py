"""The package's layout: the pipeline's core never imports its consumers, no import cycles,
small functions and modules. Read from the source with `ast` (nothing is imported)."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "jaxmpc"
UPPER = ("jaxmpc.arm", "jaxmpc.plants", "jaxmpc.experiments", "jaxmpc.validation", "jaxmpc.cli")
# These import nothing of jaxmpc.
LEAVES = (
    "jaxmpc._checks",
    "jaxmpc.linalg",
    "jaxmpc.jacobi",
    "jaxmpc.native.library",
    "jaxmpc.report",
)
MAX_FUNCTION_LINES = 100
MAX_MODULE_LINES = 400


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(name: str, path: Path, modules) -> set[str]:
    """Every jaxmpc module `name` imports, anywhere in its source (function bodies too); the
    package face `jaxmpc` itself is left out (every module is below it)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("jaxmpc")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join([*base, *([node.module] if node.module else [])])
            else:
                target = node.module or ""
            if not target.startswith("jaxmpc"):
                continue
            # `from .pkg import name` runs `pkg/__init__` whether `name` is a submodule or not.
            found.add(target)
            found |= {f"{target}.{alias.name}" for alias in node.names}
    return {m for m in found if m in modules and m not in (name, "jaxmpc")}


@pytest.fixture(scope="module")
def graph():
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _is_core(name: str) -> bool:
    return name not in ("jaxmpc",) and not name.startswith(UPPER)


def test_core_never_imports_the_upper_layers(graph):
    offending = {
        (m, t)
        for m, targets in graph.items()
        if _is_core(m)
        for t in targets
        if t.startswith(UPPER)
    }
    assert not offending, (
        f"core modules importing arm/plants/experiments/validation/cli: {offending}"
    )


def test_leaf_modules_import_nothing_of_jaxmpc(graph):
    for leaf in LEAVES:
        assert graph[leaf] == set(), f"{leaf} imports {graph[leaf]}"


def test_no_import_cycle(graph):
    # Tarjan's strongly connected components: a component of more than one module is a cycle.
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_small_functions_and_modules():
    too_long = []
    for name, path in _modules().items():
        source = path.read_text()
        lines = source.count("\n")
        if lines > MAX_MODULE_LINES:
            too_long.append(f"module {name}: {lines} lines")
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    too_long.append(f"{name}.{node.name}: {length} lines")
    assert not too_long, "\n".join(too_long)


def test_the_checker_sees_a_cycle_and_an_upward_import(tmp_path, monkeypatch):
    # The checks above must be able to fail: a two-module cycle and a core module that
    # imports an upper layer, in a throwaway package laid out like jaxmpc.
    pkg = tmp_path / "jaxmpc"
    (pkg / "arm").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "arm" / "__init__.py").write_text("")
    (pkg / "arm" / "model.py").write_text("")
    (pkg / "a.py").write_text("from . import b\n")
    (pkg / "b.py").write_text("def f():\n    from .a import x\n    from .arm import model\n")
    monkeypatch.setattr(__import__(__name__), "PACKAGE", pkg)
    modules = _modules()
    g = {name: _imports(name, path, modules) for name, path in modules.items()}
    assert g["jaxmpc.a"] == {"jaxmpc.b"}
    assert g["jaxmpc.b"] == {"jaxmpc.a", "jaxmpc.arm", "jaxmpc.arm.model"}
    with pytest.raises(AssertionError, match="import cycles"):
        test_no_import_cycle(g)
    with pytest.raises(AssertionError, match="core modules importing"):
        test_core_never_imports_the_upper_layers(g)
