"""rlshape's imports go downward only and form no cycle (module level and lazy ones).

The graph is read from the source with ``ast``: every ``import`` / ``from ... import``
inside ``rlshape/`` that names an rlshape module, at module level or inside a
function. Package ``__init__`` re-exports are not edges of their own.
"""
from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "rlshape"

#: the layers from the ground up; a part may import only parts of a lower or its own layer
LAYERS = [
    {"_torchrl", "schedules", "runtime", "optim", "envs"},
    {"data", "evaluation"},
    {"potentials"},
    {"models"},
    {"objectives"},
    {"config", "tasks", "demos"},
    {"trainers"},
    {"runs"},
]


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _imports(modules: dict[str, Path]) -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text())):
            targets: list[str] = []
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base_name = ".".join(base + ([node.module] if node.module else []))
                else:
                    base_name = node.module or ""
                for alias in node.names:
                    full = f"{base_name}.{alias.name}"
                    targets.append(full if full in modules else base_name)
            elif isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            graph[name].update(t for t in targets if t in modules and t != name
                               and modules[t].name != "__init__.py")
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def _part(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycles_inside_rlshape():
    graph = _imports(_modules())
    assert sum(map(len, graph.values())) > 50  # the parser sees the imports
    assert _cycle(graph) is None, f"import cycle: {' -> '.join(_cycle(graph))}"


def test_every_part_has_a_layer():
    parts = {_part(m) for m in _modules()} - {""}
    assert parts <= set().union(*LAYERS), parts - set().union(*LAYERS)


def test_imports_go_downward_only():
    rank = {part: i for i, layer in enumerate(LAYERS) for part in layer}
    upward = [(m, t) for m, targets in _imports(_modules()).items() for t in targets
              if _part(m) and _part(t) and rank[_part(t)] > rank[_part(m)]]
    assert not upward, upward


def test_docs_method_page_names_modules_that_exist():
    """``docs/method.md`` maps the thesis's equations to modules: each path it names exists."""
    import re

    text = (PACKAGE.parent / "docs" / "method.md").read_text()
    paths = set(re.findall(r"`((?:rlshape|tests)/[\w/]+\.py)`", text))
    assert len(paths) >= 10, paths
    missing = sorted(p for p in paths if not (PACKAGE.parent / p).exists())
    assert not missing, missing
