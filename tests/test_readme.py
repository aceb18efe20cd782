"""The README's example heater configuration is one the bridge accepts."""

import re
from pathlib import Path

import yaml

from ewh_control.hardware.bridge_config import parse_config

ROOT = Path(__file__).resolve().parents[1]


def test_readme_shelly_config_parses(tmp_path):
    text = re.search(r"```yaml\n(.*?)```", (ROOT / "README.md").read_text(), re.S).group(1)
    config = yaml.safe_load(text)
    secret = tmp_path / "mqtt_password"
    secret.write_text("s3cret\n")
    config["broker"]["password_file"] = str(secret)
    parsed = parse_config(config)
    assert parsed.relay.command_topic == "shellyplus1pm-ewh/command/switch:0"
