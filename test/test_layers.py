"""The layer order of creps_ros/layers.py, checked on every import in the package."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

from creps_ros.layers import LAYERS, SAME_LAYER_IMPORTS, THIRD_PARTY_FLOOR

PACKAGE = Path(__file__).resolve().parents[1] / "creps_ros"
RANK = {name: i for i, (name, _) in enumerate(LAYERS)}
LAYER_OF = {part: name for name, parts in LAYERS for part in parts}


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, imported module) of every import statement, deferred ones included."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
    return out


def part_of(path: Path) -> str:
    rel = path.relative_to(PACKAGE)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def violations() -> list[str]:
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path == PACKAGE / "__init__.py":
            continue
        src = part_of(path)
        assert src in LAYER_OF, f"{path}: package {src!r} is in no layer of creps_ros/layers.py"
        for line, mod in imports(path):
            top = mod.split(".")[0]
            where = f"{path.relative_to(PACKAGE.parent)}:{line} imports {mod}"
            if top == "creps_ros":
                dst = mod.split(".")[1] if "." in mod else "__init__"
                if dst in ("__init__", src):
                    continue
                if dst not in LAYER_OF:
                    found.append(f"{where}: {dst!r} is in no layer")
                elif RANK[LAYER_OF[dst]] > RANK[LAYER_OF[src]]:
                    found.append(f"{where}: upwards ({LAYER_OF[src]} -> {LAYER_OF[dst]})")
                elif (RANK[LAYER_OF[dst]] == RANK[LAYER_OF[src]]
                      and (src, dst) not in SAME_LAYER_IMPORTS):
                    found.append(f"{where}: sideways within {LAYER_OF[src]}")
            elif top in THIRD_PARTY_FLOOR and RANK[LAYER_OF[src]] < RANK[THIRD_PARTY_FLOOR[top]]:
                found.append(f"{where}: {top} belongs to {THIRD_PARTY_FLOOR[top]} and above")
    return found


def test_imports_follow_the_layers():
    found = violations()
    assert not found, "\n".join(found)


def test_nodes_do_not_import_each_other():
    """A node module imports only the shared modules of nodes/ (message conversions,
    parameters, the node runtime), never another node."""
    found = [f"{p.name}:{line} imports {mod}"
             for p in sorted((PACKAGE / "nodes").glob("*.py"))
             for line, mod in imports(p)
             if mod.startswith("creps_ros.nodes.") and mod.split(".")[2] not in (
                 "bag_common", "conversions", "fields", "params", "param_docs", "runtime",
                 "topic_messages", "safety_messages", "learner_messages", "learner_params",
                 "gate_client")]
    assert not found, "\n".join(found)


def test_the_checker_sees_an_upward_import(tmp_path, monkeypatch):
    """The check itself can fail: a core module importing rclpy or the simulator."""
    fake = tmp_path / "creps_ros"
    (fake / "core").mkdir(parents=True)
    (fake / "core" / "bad.py").write_text("import rclpy\nfrom creps_ros.sim import rover\n")
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", fake)
    found = violations()
    assert len(found) == 2 and "rclpy" in found[0] and "upwards" in found[1]


def test_unit_tests_stay_in_their_layer():
    """test/<package>/ tests its package with what lies at or below it (an integration
    test that starts nodes does so as processes, by module name)."""
    tests = PACKAGE.parent / "test"
    found = []
    for path in sorted(tests.rglob("test_*.py")):
        rel = path.relative_to(tests)
        if len(rel.parts) < 2 or rel.parts[0] not in LAYER_OF:
            continue
        own = RANK[LAYER_OF[rel.parts[0]]]
        for line, mod in imports(path):
            parts = mod.split(".")
            if parts[0] == "creps_ros" and len(parts) > 1 and parts[1] in LAYER_OF and (
                    RANK[LAYER_OF[parts[1]]] > own):
                found.append(f"test/{rel}:{line} imports {mod}")
    assert not found, "\n".join(found)


def module_graph(package: Path) -> dict[str, set[str]]:
    """module -> the package modules it imports (deferred imports included; an import of
    a package counts as one of its ``__init__``)."""
    names = {}
    for path in package.rglob("*.py"):
        rel = path.relative_to(package.parent).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        names[".".join(parts)] = path
    graph: dict[str, set[str]] = {}
    for name, path in names.items():
        edges = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            mods = []
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                mods = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            edges |= {m for m in mods if m in names and m != name}
        graph[name] = edges
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles of ``graph``: its strongly connected components of more than one
    module (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    top = stack.pop()
                    on_stack.discard(top)
                    component.append(top)
                    if top == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_no_import_circle():
    """No module imports, directly or through others, a module that imports it (a
    package's ``__init__`` importing its own modules aside)."""
    graph = module_graph(PACKAGE)
    for name in graph:   # a package may re-export its modules
        graph[name] = {m for m in graph[name] if not m.startswith(name + ".")}
    found = cycles(graph)
    assert not found, "import circles:\n" + "\n".join(" <-> ".join(c) for c in found)


def test_the_circle_check_sees_a_circle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert cycles(graph) == [["a", "b", "c"]]


def test_messages_that_share_a_name_with_a_logic_type_are_imported_as_msg():
    """Anywhere in the package, a message type named like a class of the logic
    (GateVerdict, Certificate, ActivePolicy, EpisodeRecord, UnsafeEvent) is imported as
    ``<Name>Msg``, so the two never collide in a module."""
    trees = {path: ast.parse(path.read_text(), str(path))
             for path in sorted(PACKAGE.rglob("*.py"))}
    logic = {node.name for tree in trees.values() for node in ast.walk(tree)
             if isinstance(node, ast.ClassDef)}
    assert {"GateVerdict", "Certificate", "ActivePolicy", "EpisodeRecord"} <= logic
    found = []
    for path, tree in trees.items():
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module == "creps_ros_interfaces.msg":
                found += [f"{path.relative_to(PACKAGE.parent)}:{node.lineno} imports "
                          f"{a.name} as {a.asname or a.name}"
                          for a in node.names
                          if a.name in logic and a.asname != f"{a.name}Msg"]
    assert not found, "\n".join(found)
