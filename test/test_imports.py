"""The package's import graph: no cycle, and argparse only in integer_ros/cli/.

The graph holds every ``import`` statement, those inside functions too; modules loaded by
name (``importlib.import_module``: the bench sections, the simulator's lazy names) are
not in it.
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "integer_ros"
# modules outside cli/ that register a verb's arguments themselves; each must really import
# argparse, so that the list shrinks when one stops
ARGPARSE_OUTSIDE_CLI: set[str] = set()


def modules(root: Path = PACKAGE) -> dict[str, Path]:
    """Dotted module name -> file, for every module of the package at ``root``."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = path.relative_to(root.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def imports(path: Path, name: str) -> list[tuple[str, str | None]]:
    """Every import anywhere in the file (functions included) as ``(module, imported name)``:
    ``import a.b`` gives ``("a.b", None)``, ``from a import b`` ``("a", "b")``; relative
    imports resolved against ``name``."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(alias.name, None) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([node.module] if node.module else []))
            out += [(base, alias.name) for alias in node.names]
    return out


def import_graph(found: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the package's modules it imports: ``from pkg import mod`` is an edge to
    ``pkg.mod`` where that is a module, else to ``pkg``."""
    graph = {}
    for name, path in found.items():
        targets = set()
        for module, attr in imports(path, name):
            full = f"{module}.{attr}" if attr else module
            if full in found:
                targets.add(full)
            elif module in found:
                targets.add(module)
        graph[name] = targets - {name}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a path ``[a, b, ..., a]``, or None."""
    state: dict[str, int] = {}  # 1: on the DFS stack, 2: done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_package_has_no_import_cycle():
    found = modules()
    graph = import_graph(found)
    assert len(found) > 100 and sum(map(len, graph.values())) > 100  # the graph was parsed
    assert graph["integer_ros.cli.main"] >= {"integer_ros.cli.evaluate",
                                             "integer_ros.cli.adapt_experiment"}
    assert "integer_ros.evaluation.replay" in graph["integer_ros.ros.tools.live_eval"]
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_argparse_only_in_the_cli():
    users = {name for name, path in modules().items()
             if any(module == "argparse" for module, _ in imports(path, name))}
    assert "integer_ros.cli.main" in users
    outside = {n for n in users if not n.startswith("integer_ros.cli.")}
    assert outside == ARGPARSE_OUTSIDE_CLI, sorted(outside)


def test_a_cycle_through_a_function_level_import_is_found(tmp_path):
    pkg = tmp_path / "integer_ros"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from integer_ros.sub import b\n")
    (pkg / "sub" / "b.py").write_text("def f():\n    from ..c import g\n")
    (pkg / "c.py").write_text("import integer_ros.a\ndef g():\n    pass\n")
    graph = import_graph(modules(pkg))
    assert graph["integer_ros.a"] == {"integer_ros.sub.b"}  # not the package sub itself
    assert find_cycle(graph) == ["integer_ros.a", "integer_ros.sub.b", "integer_ros.c",
                                 "integer_ros.a"]
    (pkg / "c.py").write_text("def g():\n    pass\n")
    assert find_cycle(import_graph(modules(pkg))) is None
