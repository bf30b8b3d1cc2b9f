"""The package's modules import one another without cycles (every import statement counts,
those inside functions too): a cycle ties two modules' changes together and makes the
import order matter."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def module_graph(package: Path) -> dict[str, set[str]]:
    """Module name -> the package's modules it imports, from the sources (a package's
    __init__, which every import of a submodule runs first, only where named itself)."""
    files = {}
    for path in sorted(package.rglob("*.py")):
        parts = path.relative_to(package.parent).with_suffix("").parts
        files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph = {}
    for name, path in files.items():
        base = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                target = ".".join((base[:len(base) - node.level + 1] if node.level else []) +
                                  ([node.module] if node.module else []))
                # `from pkg import sub` imports the submodule; `from mod import name`, mod
                submodules = {f"{target}.{a.name}" for a in node.names} & set(files)
                deps |= submodules or ({target} & set(files))
            elif isinstance(node, ast.Import):
                deps |= {a.name for a in node.names if a.name in files}
        graph[name] = deps - {name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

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
            component = set()
            while not component or w != v:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
            if len(component) > 1:
                found.append(component)
    for v in graph:
        if v not in index:
            visit(v)
    return found


@pytest.fixture(scope="module")
def graphs() -> dict[str, dict[str, set[str]]]:
    """Each package's module graph, parsed once for this file's tests (~1 CPU-second)."""
    return {package: module_graph(ROOT / package) for package in ("tbuffer", "raytrace_ref")}


def test_no_import_cycles(graphs):
    for package, graph in graphs.items():
        found = cycles(graph)
        assert found == [], package


def test_the_cycle_finder_sees_a_cycle(graphs):
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [{"a", "b", "c"}]
    assert "tbuffer.tools.cli" in graphs["tbuffer"]["tbuffer.tools.where"]
