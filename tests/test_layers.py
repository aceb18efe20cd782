"""The package layers point one way and no module imports itself back, lazy imports included.

msg_schemas (the contract) <- ewh_sim, tariff_monitor <- ewh_control. The graph is read from the
source (AST), so an import inside a function counts as much as one at the top of a file.
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RANK = {"msg_schemas": 0, "ewh_sim": 1, "tariff_monitor": 1, "ewh_control": 2}


def _module(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports (a package import counts as its __init__)."""
    files = {_module(p): p for pkg in RANK for p in (ROOT / pkg).rglob("*.py")}
    graph = {}
    for name, path in files.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            deps |= {t for t in targets if t in files and t != name}
        graph[name] = deps
    return graph


def test_no_import_runs_up_the_layers():
    upward = [f"{m} imports {d}" for m, deps in import_graph().items() for d in deps
              if RANK[d.split(".")[0]] > RANK[m.split(".")[0]]]
    assert not upward, upward


def test_no_import_cycle():
    graph, state, cycles = import_graph(), {}, []

    def visit(node, path):
        state[node] = "open"
        for dep in sorted(graph[node]):
            if state.get(dep) == "open":
                cycles.append(" -> ".join(path[path.index(dep):] + [dep]))
            elif dep not in state:
                visit(dep, path + [dep])
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert not cycles, cycles
