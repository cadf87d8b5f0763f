"""The package layout: no import cycle anywhere, and the dependencies point down the pipeline."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "fittsctl"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, modules: set[str]) -> set[str]:
    """Every fittsctl module that ``path`` imports, at module level or inside functions."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            # "from fittsctl import trapezoid" imports the module fittsctl.ocp.trapezoid
            names = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
        else:
            continue
        found.update(name for name in names if name in modules)
    return found


def _graph() -> dict[str, set[str]]:
    paths = sorted(PACKAGE.rglob("*.py"))
    modules = {_module_name(path) for path in paths}
    graph = {_module_name(path): _imports(path, modules) for path in paths}
    # a package imports its __init__ on the way to a submodule; "fittsctl" itself holds only the version
    return {module: {target for target in targets if target != "fittsctl"} - {module} for module, targets in graph.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, str] = {}
    path: list[str] = []

    def visit(module: str) -> list[str] | None:
        state[module] = "open"
        path.append(module)
        for target in sorted(graph.get(module, ())):
            if state.get(target) == "open":
                return path[path.index(target):] + [target]
            if target not in state and (found := visit(target)):
                return found
        state[module] = "done"
        path.pop()
        return None

    for module in sorted(graph):
        if module not in state and (found := visit(module)):
            return found
    return None


def test_the_import_graph_has_no_cycle():
    graph = _graph()
    assert len(graph) > 40 and "fittsctl.ocp.transcription" in graph["fittsctl.ocp.problem"]
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))
    rooms = _room_graph(graph)
    assert _cycle(rooms) is None, " -> ".join(_cycle(rooms))


def test_the_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


ROOMS = ["errors", "kinematics", "metrics", "model_folder", "config", "models", "ocp", "control", "runs", "analysis", "report", "cli",
         "__main__"]
"""The package's rooms from the bottom up: a module may import its own room and the rooms below it. The
modules at the top (errors, the arm's sizes and geometry that the config validates against, the Fitts
measures, a model folder's saved functions that the config loads and checks, the config) are below every
package."""

MAX_TOP_LEVEL_MODULES = 8


def _room(module: str) -> str:
    return module.split(".")[1]


def _room_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    rooms: dict[str, set[str]] = {}
    for module, targets in graph.items():
        if module != "fittsctl":
            rooms.setdefault(_room(module), set()).update(_room(target) for target in targets if _room(target) != _room(module))
    return rooms


def _upward(graph: dict[str, set[str]]) -> list[str]:
    rank = {room: index for index, room in enumerate(ROOMS)}
    return sorted(f"{module} -> {target}" for module, targets in graph.items() if module != "fittsctl"
                  for target in targets if rank[_room(target)] > rank[_room(module)])


def test_every_module_lives_in_a_room_and_few_at_the_top():
    graph = _graph()
    assert {_room(module) for module in graph if module != "fittsctl"} == set(ROOMS)
    top_level = sorted(path.name for path in PACKAGE.glob("*.py"))
    assert len(top_level) <= MAX_TOP_LEVEL_MODULES, top_level


def test_dependencies_point_down_the_pipeline():
    assert _upward(_graph()) == []


def test_an_upward_import_is_found():
    graph = {"fittsctl.ocp.problem": {"fittsctl.runs.storage", "fittsctl.models.arm"}, "fittsctl.models.arm": {"fittsctl.config"}}
    assert _upward(graph) == ["fittsctl.ocp.problem -> fittsctl.runs.storage"]


def test_each_package_says_what_lives_there_and_what_it_may_import():
    for init in sorted(PACKAGE.glob("*/__init__.py")):
        docstring = ast.get_docstring(ast.parse(init.read_text())) or ""
        modules = sorted(path.stem for path in init.parent.glob("*.py") if path.stem != "__init__")
        modules += sorted(path.name + "/" for path in init.parent.iterdir() if (path / "__init__.py").exists())
        assert [module for module in modules if f"``{module}``" not in docstring] == [], init
        assert "import" in docstring, f"{init}: its docstring must say what the package may import"
