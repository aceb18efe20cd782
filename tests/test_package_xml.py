"""package.xml declares every third-party package the installed code imports.

A machine that installs the package with rosdep (an apt-installed Jazzy, docs/ros.md) gets only
what package.xml names: an import it omits fails there at start-up, never here where the venv
has everything. Each import of the four packages and the launch file, lazy ones included, must
map to an exec_depend key or to the pip-only list in package.xml's comment.
"""

import ast
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIRST_PARTY = {"ewh_control", "ewh_sim", "tariff_monitor", "msg_schemas"}
# import name -> rosdep key (ROS packages are their own key)
ROSDEP = {"numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml",
          "paho": "python3-paho-mqtt", "serial": "python3-serial", "pandas": "python3-pandas",
          "matplotlib": "python3-matplotlib", "PIL": "python3-pil", "tqdm": "python3-tqdm",
          "torch": "python3-torch", "numba": "python3-numba", "gymnasium": "python3-gymnasium-pip"}
# import name -> PyPI distribution, for what has no rosdep key
PIP = {"safetensors": "safetensors", "mcap": "mcap", "mcap_ros2": "mcap-ros2-support",
       "pvlib": "pvlib", "pyarrow": "pyarrow", "dsmr_parser": "dsmr-parser",
       "foxglove": "foxglove-sdk", "foxglove_websocket": "foxglove-websocket",
       "websockets": "websockets", "highspy": "highspy", "ray": "ray"}


def third_party_imports() -> dict[str, str]:
    """Top-level third-party module -> the first file that imports it."""
    found = {}
    files = [f for pkg in sorted(FIRST_PARTY) for f in sorted((ROOT / pkg).rglob("*.py"))]
    for f in files + sorted((ROOT / "launch").glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top not in FIRST_PARTY and top not in sys.stdlib_module_names:
                    found.setdefault(top, str(f.relative_to(ROOT)))
    return found


def declared() -> tuple[set[str], set[str]]:
    text = (ROOT / "package.xml").read_text()
    keys = set(re.findall(r"<exec_depend>([^<]+)</exec_depend>", text))
    pip = set(re.search(r"pip-only:([^(]+)", text).group(1).split())
    return keys, pip


def test_every_import_is_declared_in_package_xml():
    keys, pip = declared()
    missing = []
    for module, where in sorted(third_party_imports().items()):
        if module in PIP:
            ok = PIP[module] in pip
        else:
            ok = ROSDEP.get(module, module) in keys      # ROS packages: the name is the key
        if not ok:
            missing.append(f"{module} (imported by {where})")
    assert not missing, f"package.xml does not declare: {', '.join(missing)}"


def test_the_pip_only_list_names_installed_pins():
    """Every pip-only name is pinned in requirements.txt (what the venv installs)."""
    pins = {line.split("==")[0].split("[")[0].strip().lower()
            for line in (ROOT / "requirements.txt").read_text().splitlines()
            if "==" in line and not line.startswith("#")}
    _, pip = declared()
    assert pip <= pins, f"pip-only names without a pin in requirements.txt: {sorted(pip - pins)}"
