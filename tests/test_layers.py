"""The package layers point one way and no module or room imports itself back, lazy imports included.

msg_schemas (the contract) <- ewh_sim, tariff_monitor <- ewh_control. The graph is read from the
source (AST), so an import inside a function counts as much as one at the top of a file, and so
does a module named in a string ("ewh_control.agent.node", "module:Class"): the controller
registry and the launcher's child processes name their modules that way.

A room is a subpackage of ewh_control (or one of its few top-level modules), or one of the other
three packages whole: no two rooms import each other, directly or around a circle.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RANK = {"msg_schemas": 0, "ewh_sim": 1, "tariff_monitor": 1, "ewh_control": 2}


def _module(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(strings: bool = False) -> dict[str, set[str]]:
    """Module -> the project modules it imports (a package import counts as its __init__, `from
    package import module` as the module alone) and, with `strings`, names in a string."""
    files = {_module(p): p for pkg in RANK for p in (ROOT / pkg).rglob("*.py")}
    graph = {}
    for name, path in files.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                subs = [f"{node.module}.{a.name}" for a in node.names]
                targets = subs if all(t in files for t in subs) else [node.module] + subs
            elif strings and isinstance(node, ast.Constant) and isinstance(node.value, str) and "." in node.value:
                targets = [node.value.split(":")[0]]
            else:
                continue
            deps |= {t for t in targets if t in files and t != name}
        graph[name] = deps
    return graph


def room(module: str) -> str:
    """ewh_control.<room>...; the other packages are one room each."""
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "ewh_control" and len(parts) > 1 else parts[0]


def cycles_of(graph: dict[str, set[str]]) -> list[str]:
    state, cycles = {}, []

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
    return cycles


def test_no_import_runs_up_the_layers():
    upward = [f"{m} imports {d}" for m, deps in import_graph().items() for d in deps
              if RANK[d.split(".")[0]] > RANK[m.split(".")[0]]]
    assert not upward, upward


def test_no_import_cycle():
    cycles = cycles_of(import_graph())
    assert not cycles, cycles


def test_no_two_rooms_import_each_other():
    rooms: dict[str, set[str]] = {}
    for module, deps in import_graph(strings=True).items():
        rooms.setdefault(room(module), set()).update(room(d) for d in deps)
    for name, deps in rooms.items():
        deps.discard(name)
    cycles = cycles_of(rooms)
    assert not cycles, cycles


def test_the_tree_shows_the_rooms():
    """At most two modules beside ewh_control's subpackages, and none over 500 lines."""
    top = sorted(p.name for p in (ROOT / "ewh_control").glob("*.py") if p.name != "__init__.py")
    assert len(top) <= 2, top
    long = {str(p.relative_to(ROOT)): n for pkg in RANK for p in (ROOT / pkg).rglob("*.py")
            if (n := len(p.read_text().splitlines())) > 500}
    assert not long, long


def test_the_old_paths_a_user_may_have_scripted_still_work():
    """`ewh_control.launch` and `ewh_control.simulation` were modules before they became rooms."""
    import subprocess
    import sys

    import ewh_control.launch as launch
    from ewh_control.launch.single import main
    from ewh_control.simulation import Trace, make_scenario, run_in_process, summarize  # noqa: F401

    assert launch.main is main and launch.parse_args([]).days is not None
    with pytest.raises(AttributeError, match="ewh_control.launch.single"):
        launch.no_such_name  # noqa: B018
    out = subprocess.run([sys.executable, "-m", "ewh_control.launch", "--help"], capture_output=True,
                         text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0 and "--days" in out.stdout, out.stderr
