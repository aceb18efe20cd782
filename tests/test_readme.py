"""The README and docs/ stay true: example heater configurations parse, named modules and
executables exist, every relative link resolves, the architecture figure script runs."""

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from ewh_control.hardware.bridge_config import parse_config

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _text() -> str:
    return "\n".join(p.read_text() for p in PAGES)


def test_every_example_heater_configuration_parses(tmp_path):
    blocks = [b for p in PAGES for b in re.findall(r"```yaml\n(.*?)```", p.read_text(), re.S)]
    assert blocks
    secret = tmp_path / "mqtt_password"
    secret.write_text("s3cret\n")
    shelly = yaml.safe_load((ROOT / "ewh_control/hardware/config/shelly_plus_1pm.yaml").read_text())
    for text in blocks:
        config = yaml.safe_load(text)
        if "broker" not in config:  # a section shown alone: it must fit into a whole configuration
            config = {**shelly, **config}
        config["broker"]["password_file"] = str(secret)
        parsed = parse_config(config)
        assert parsed.relay.command_topic == "shellyplus1pm-ewh/command/switch:0"


def test_every_python_module_and_executable_named_exists():
    modules = set(re.findall(r"python -m ([a-z_][a-z_.]*[a-z_])", _text()))
    assert "ewh_control.learning.train" in modules
    missing = [m for m in sorted(modules) if importlib.util.find_spec(m) is None]
    assert not missing, missing
    setup = (ROOT / "setup.py").read_text()
    executables = set(re.findall(r"ros2 run ewh_control (\w+)", _text()))
    assert executables and not [e for e in executables if f'"{e} = ' not in setup]


def test_every_source_file_named_exists():
    """A path such as `ewh_control/launch/single.py` in the docs names a file of the tree."""
    named = set(re.findall(r"\b((?:ewh_control|ewh_sim|tariff_monitor|msg_schemas|tests|bench)/[\w/]+\.py)\b", _text()))
    assert "ewh_control/agent/core.py" in named
    missing = [n for n in sorted(named) if not (ROOT / n).is_file()]
    assert not missing, missing


def test_every_relative_link_resolves():
    broken = [f"{p.relative_to(ROOT)}: {target}" for p in PAGES
              for target in re.findall(r"\]\(([^)#:]+)\)", p.read_text())
              if not (p.parent / target).exists()]
    assert not broken, broken


@pytest.mark.parametrize("script", ["docs/architecture.py"])
def test_figure_script_writes_its_png(tmp_path, script):
    out = tmp_path / "figure.png"
    subprocess.run([sys.executable, str(ROOT / script), "--out", str(out)], check=True, timeout=120,
                   capture_output=True)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
