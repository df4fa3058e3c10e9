"""geoloc's modules import one another without cycles.

Every ``import`` of a geoloc module counts, those inside functions too: an import deferred
into a function to dodge a cycle is still a dependency. Only ``if TYPE_CHECKING:`` blocks are
left out (they never run).
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "geoloc"


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


class _Imports(ast.NodeVisitor):
    def __init__(self, module: str, is_package: bool, known: set[str]) -> None:
        self.package = module if is_package else module.rpartition(".")[0]
        self.known = known
        self.found: set[str] = set()

    def visit_If(self, node: ast.If) -> None:
        if "TYPE_CHECKING" in ast.unparse(node.test):
            for child in node.orelse:
                self.visit(child)
        else:
            self.generic_visit(node)

    def visit_Import(self, node: ast.Import) -> None:
        self.found |= {a.name for a in node.names if a.name in self.known}

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        base = node.module or ""
        if node.level:
            parent = self.package.split(".")[: len(self.package.split(".")) - node.level + 1]
            base = ".".join([*parent, base] if base else parent)
        for alias in node.names:
            target = f"{base}.{alias.name}"  # a submodule, or else a name defined in ``base``
            self.found.add(target if target in self.known else base)
        self.found &= self.known


def import_graph() -> dict[str, set[str]]:
    """Each geoloc module -> the geoloc modules it imports."""
    modules = _modules()
    graph = {}
    for name, path in modules.items():
        visitor = _Imports(name, path.name == "__init__.py", set(modules))
        visitor.visit(ast.parse(path.read_text(), str(path)))
        graph[name] = visitor.found - {name}
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[str]:
    """One cycle ``a -> b -> a`` through each group of modules that import one another in a
    circle, with the group's other members."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    groups: list[set[str]] = []

    def connect(v: str) -> None:  # Tarjan's algorithm
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = set()
            while True:
                w = stack.pop()
                group.add(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(group)

    for v in sorted(graph):
        if v not in index:
            connect(v)
    cycles = []
    for group in groups:
        start = min(group)
        paths = {start: [start]}
        frontier = [start]
        while frontier:  # breadth first: the shortest way back to ``start``
            v = frontier.pop(0)
            if start in graph[v]:
                cycle = " -> ".join([*paths[v], start])
                rest = sorted(group - set(paths[v]))
                cycles.append(f"{cycle} (tied in with {', '.join(rest)})" if rest else cycle)
                break
            for w in sorted(graph[v] & group):
                if w not in paths:
                    paths[w] = [*paths[v], w]
                    frontier.append(w)
    return sorted(cycles)


def test_find_cycles_reports_each_cycle() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": {"f"}, "f": {"e", "g"}}
    graph["g"] = {"f"}
    assert find_cycles(graph) == ["a -> b -> c -> a", "e -> f -> e (tied in with g)"]
    assert find_cycles({"a": {"b"}, "b": set()}) == []


def test_the_graph_sees_deferred_and_package_imports() -> None:
    graph = import_graph()
    assert "geoloc.data.seven_scenes" in graph["geoloc.data.registry"]
    # ``from geoloc.training import train`` inside ``run``
    assert "geoloc.training" in graph["geoloc.cli.train"]
    assert "geoloc.data.synth.textures" in graph["geoloc.data.synth.scene"]


def test_no_import_cycles() -> None:
    cycles = find_cycles(import_graph())
    assert not cycles, "import cycles in geoloc/:\n  " + "\n  ".join(cycles)


# package -> the packages it must never import (deferred imports count): each job's code sees
# only the layers below it (docs/conventions.md, "Layers")
_UPPER = ("runtime", "training", "evaluation", "paper", "localize", "cli")
FORBIDDEN = {
    **{low: (*_UPPER, "mapping") for low in ("geometry", "io", "models", "data", "reporting")},
    "mapping": _UPPER,
    "runtime": ("training", "evaluation", "paper", "localize", "cli"),
    "localize": ("training", "evaluation", "paper", "cli"),
    "evaluation": ("training", "paper", "localize", "cli"),
    "training": ("paper", "localize", "cli", "evaluation.evaluator", "evaluation.scoring"),
    "paper": ("localize", "cli"),
}


def _within(module: str, package: str) -> bool:
    name = f"geoloc.{package}"
    return module == name or module.startswith(name + ".")


def test_layers_import_only_downwards() -> None:
    wrong = [
        f"{module} imports {target}"
        for module, targets in import_graph().items()
        for package, banned in FORBIDDEN.items()
        if _within(module, package)
        for target in sorted(targets)
        if any(_within(target, b) for b in banned)
    ]
    assert not wrong, "imports against the layers:\n  " + "\n  ".join(wrong)
