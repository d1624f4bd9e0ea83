"""The floors of the house, read from the source: which racing module imports which.

Every import counts, a function's too, since it runs up a floor or closes a circle as surely as
one at the top of the file.
"""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "racing"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(path): path for path in PACKAGE.rglob("*.py")}


def _imported(name: str) -> str | None:
    """The racing module an import of ``name`` loads (itself, or the module it is a name in)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(module: str) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(MODULES[module].read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found.update(f"{node.module}.{alias.name}" for alias in node.names)  # a submodule by name
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
    return {m for m in map(_imported, (n for n in found if n.split(".")[0] == "racing")) if m and m != module}


GRAPH = {module: _imports(module) for module in MODULES}


def _under(*packages: str) -> set[str]:
    return {m for m in MODULES if any(m == p or m.startswith(p + ".") for p in packages)}


def _imports_of(*packages: str) -> set[str]:
    return set().union(*(GRAPH[m] for m in _under(*packages)))


def test_agent_and_perception_never_import_each_other():
    assert not _imports_of("racing.agents") & _under("racing.perception", "racing.coupling")
    assert not _imports_of("racing.perception") & _under("racing.agents", "racing.coupling")
    assert not _imports_of("racing.sim", "racing.envs") & _under("racing.agents", "racing.perception",
                                                                 "racing.coupling")


def test_nothing_imports_the_cli():
    outside = {m: GRAPH[m] & _under("racing.cli") for m in MODULES if m not in _under("racing.cli")}
    assert not {m: found for m, found in outside.items() if found}


def test_no_import_circles():
    """Depth-first over the graph; a module met again while it is still open closes a circle."""
    state, circles = {}, []

    def visit(module: str, path: list[str]) -> None:
        state[module] = "open"
        for other in sorted(GRAPH[module]):
            if state.get(other) == "open":
                circles.append(path[path.index(other):] + [module, other] if other in path else [module, other])
            elif other not in state:
                visit(other, path + [module])
        state[module] = "done"

    for module in sorted(MODULES):
        if module not in state:
            visit(module, [])
    assert not circles, "\n".join(" -> ".join(c) for c in circles)


def test_the_graph_sees_function_level_imports_and_submodules_by_name():
    assert "racing.perception.segmentation.model" in GRAPH["racing.coupling.oracle_driver"]  # inside a method
    assert "racing.evaluation.telemetry_plots" in GRAPH["racing.evaluation.telemetry_runs"]
