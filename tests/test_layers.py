"""The package's layers only look down: an import graph over ``ast`` with no
cycle and no arrow from a lower layer to a higher one, and no stage module
importing another (they share paths through ``core.layout``)."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "depthlight_usd"
#: lowest first; a module may import its own layer or lower ones
LAYERS = (
    ("depthlight_usd.errors", "depthlight_usd.version"),
    ("depthlight_usd.core",),
    ("depthlight_usd.usd",),
    ("depthlight_usd.models", "depthlight_usd.lightfit", "depthlight_usd.sequence",
     "depthlight_usd.emission"),
    ("depthlight_usd.framework",),
    ("depthlight_usd.stages", "depthlight_usd.render", "depthlight_usd.comp"),
    ("depthlight_usd.pipeline",),
    ("depthlight_usd.console", "depthlight_usd.eval", "depthlight_usd.bench", "depthlight_usd.farm", "depthlight_usd"),
)
#: sibling packages of one layer that must not import each other
SIBLINGS = ("depthlight_usd.stages", "depthlight_usd.render", "depthlight_usd.comp")


def module_name(path: Path, root: Path = PACKAGE) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(root: Path = PACKAGE) -> dict:
    """``module -> set of depthlight_usd modules it imports`` (top-level and
    function-level imports alike: a lazy import is still an arrow)."""
    modules = {module_name(p, root): p for p in root.rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        targets = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = name.split(".") if is_package else name.split(".")[:-1]
                    anchor = anchor[: len(anchor) - node.level + 1]
                    base = ".".join(anchor + ([node.module] if node.module else []))
                for alias in node.names:
                    candidate = f"{base}.{alias.name}"
                    targets.add(candidate if candidate in modules else base)
            elif isinstance(node, ast.Import):
                targets.update(alias.name for alias in node.names)
        graph[name] = {t for t in targets if t.startswith("depthlight_usd") and t != name and t in modules}
    return graph


def layer_of(module: str) -> int:
    best, best_len = None, -1
    for index, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best_len:
                best, best_len = index, len(prefix)
    assert best is not None, f"{module} is in no layer: add it to LAYERS"
    return best


def find_cycle(graph: dict):
    """One import cycle as a list of modules, or None (depth-first search)."""
    state, stack = {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for target in sorted(graph.get(node, ())):
            if state.get(target) == "open":
                return stack[stack.index(target):] + [target]
            if target not in state:
                found = visit(target)
                if found:
                    return found
        stack.pop()
        state[node] = "done"
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def upward_arrows(graph: dict) -> list:
    arrows = []
    for source, targets in graph.items():
        for target in targets:
            if layer_of(target) > layer_of(source):
                arrows.append(f"{source} -> {target}")
            sibling = [p for p in SIBLINGS if source.startswith(p + ".") or source == p]
            if sibling and target.startswith(tuple(s + "." for s in SIBLINGS if s != sibling[0])):
                arrows.append(f"{source} -> {target} (sibling)")
            if (source.startswith("depthlight_usd.stages.") and target.startswith("depthlight_usd.stages.")):
                arrows.append(f"{source} -> {target} (stage imports stage)")
    return sorted(arrows)


def test_the_package_has_no_import_cycle():
    assert find_cycle(import_graph()) is None


def test_no_module_imports_upward_or_a_sibling_stage():
    assert upward_arrows(import_graph()) == []


@pytest.mark.parametrize("bad", ["cycle", "upward"])
def test_the_scan_finds_a_planted_cycle_and_an_upward_import(tmp_path, bad):
    """The checks can fail: a toy package with the defect is caught."""
    root = tmp_path / "depthlight_usd"
    (root / "core").mkdir(parents=True)
    (root / "stages").mkdir()
    for init in (root / "__init__.py", root / "core" / "__init__.py", root / "stages" / "__init__.py"):
        init.write_text("")
    (root / "core" / "a.py").write_text("def f():\n    from depthlight_usd.stages import b\n")
    (root / "stages" / "b.py").write_text("from depthlight_usd.core import a\n" if bad == "cycle" else "x = 1\n")
    graph = import_graph(root)
    assert "depthlight_usd.stages.b" in graph["depthlight_usd.core.a"]
    if bad == "cycle":
        assert find_cycle(graph) is not None
    assert "depthlight_usd.core.a -> depthlight_usd.stages.b" in upward_arrows(graph)
