"""The imports read one way: no circle among the study's and the analysis's modules, and nothing in
the numeric core reaches the storage (MLflow, the store, runs, receipts) or a command line.

Read from the source with `ast` (every import, at the top of a module or inside a function), so a
module that imported the store only lazily would still count.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

NUMERIC_CORE = ("study.agent", "study.ppo", "study.backprop", "study.fast_update", "study.optim",
                "study.attack", "study.fast_attack", "study.las", "study.lander", "study.envs",
                "study.adversarial", "study.adversary", "study.adversary_training", "study.selection",
                "study.evaluate", "study.train", "analysis.stats", "analysis.verdicts")
"""the method: the agent, PPO, the attacks, the environments, training and evaluation, the statistics"""
STORAGE_AND_COMMAND_LINES = ("study.tracking", "study.tracked_run", "study.trained_agent", "study.jobs",
                             "study.receipts", "study.transfer", "study.cli", "analysis.loader", "analysis.cli")
"""what the numeric core must not reach; mlflow itself too"""


def _modules() -> dict[str, Path]:
    modules = {}
    for package in ("study", "analysis"):
        for path in (ROOT / package).rglob("*.py"):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            modules[name.removesuffix(".__init__")] = path
    return modules


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """Every module of ours or of mlflow that `path` imports; `from study import attack` is
    study.attack, not the package study (whose __init__ the import runs but does not use)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            submodules = {f"{node.module}.{alias.name}" for alias in node.names} & modules.keys()
            found.update(submodules)
            if len(submodules) < len(node.names):
                found.add(node.module)
    return {name for name in found if name in modules or name.split(".")[0] == "mlflow"}


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(path, modules) - {name} for name, path in modules.items()}


def _reached(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for name in graph.get(todo.pop(), ()):
            if name not in seen:
                seen.add(name)
                todo.append(name)
    return seen


def _cycle(graph: dict[str, set[str]]) -> list[str]:
    """One circle of imports, or [] (depth-first search, grey = on the current path)."""
    state: dict[str, int] = {}

    def visit(name: str, path: list[str]) -> list[str]:  # path: the imports from the start to name
        state[name] = 1
        for other in sorted(graph.get(name, ())):
            if state.get(other) == 1:
                return path[path.index(other):] + [other]
            if other in graph and not state.get(other):
                found = visit(other, path + [other])
                if found:
                    return found
        state[name] = 2
        return []

    for name in sorted(graph):
        if not state.get(name):
            found = visit(name, [name])
            if found:
                return found
    return []


def test_the_modules_import_one_way():
    graph = _graph()
    assert len(graph) > 40 and "study.train" in graph
    assert _cycle(graph) == []


def test_the_numeric_core_reaches_neither_storage_nor_a_command_line():
    graph = _graph()
    for name in NUMERIC_CORE:
        assert name in graph, name
        reached = _reached(graph, name)
        assert not reached & set(STORAGE_AND_COMMAND_LINES), (name, sorted(reached & set(STORAGE_AND_COMMAND_LINES)))
        assert not {other for other in reached if other.split(".")[0] == "mlflow"}, name


def test_the_checks_see_a_circle_and_a_core_module_that_reaches_the_store():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycle(graph) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) == []
    graph = _graph()
    graph["study.ppo"] = graph["study.ppo"] | {"study.receipts"}
    assert "study.receipts" in _reached(graph, "study.ppo")
