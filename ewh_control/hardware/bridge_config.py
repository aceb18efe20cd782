"""The MQTT bridge's YAML file: broker, relay and sensor topics, payload formats, units (pure).

Schema (see docs/connect-your-heater.md and ewh_control/hardware/config/*.yaml):

    broker:       host, port (1883), client_id, keepalive_s (30), username, password or
                  password_file, tls {ca_certs, certfile, keyfile, insecure}, reconnect_min_s (1),
                  reconnect_max_s (120)
    relay:        command_topic, payload_on, payload_off, qos (1), retain (false), republish_s (60),
                  state {topic, field}           (optional: what the device reports)
    power:        topic, field, unit W|kW        (optional: element power)
    temperatures: t_backup {topic, field, unit C|F} (required: the probe nearest mid-height),
                  t_top {...}                     (optional)
    poll:         topic, payload, interval_s (30) (optional: ask a device that reports only on
                  change, e.g. a Shelly, to publish its status, so fresh readings keep coming)
    home_assistant: discovery_prefix (homeassistant), device_id (client_id with [a-zA-Z0-9_-]
                  only), device_name (Water heater), base_topic (ewh/<device_id>) (optional:
                  publish Home Assistant MQTT discovery, see ewh_control.hardware.ha_discovery)

`field` is a dot path into a JSON payload (`temperature.tC`, `sensors.0.value`); without it the
payload is a plain number (or on/off word for the relay state). Errors raise BridgeConfigError
naming the file and the key.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import yaml

POWER_UNITS = {"W": 1.0, "kW": 1000.0}
TEMPERATURE_UNITS = ("C", "F")
_ON_WORDS = {"on": 1.0, "true": 1.0, "1": 1.0, "off": 0.0, "false": 0.0, "0": 0.0}


class BridgeConfigError(ValueError):
    """A bridge YAML file that does not match the schema."""


@dataclass(frozen=True)
class Tls:
    ca_certs: str | None = None
    certfile: str | None = None
    keyfile: str | None = None
    insecure: bool = False


@dataclass(frozen=True)
class Broker:
    host: str
    port: int = 1883
    client_id: str = "ewh-bridge"
    keepalive_s: int = 30
    username: str | None = None
    password: str | None = None
    tls: Tls | None = None
    reconnect_min_s: float = 1.0
    reconnect_max_s: float = 120.0


@dataclass(frozen=True)
class Source:
    """Where one measured value arrives and how to read it; `unit` converts it to W or C."""

    topic: str
    field: str | None = None
    unit: str = ""

    def value(self, payload: bytes) -> float:
        """The number in `payload`, in W or C; NaN if the payload does not hold one."""
        raw = extract(payload, self.field)
        if isinstance(raw, bool) or not isinstance(raw, (int, float, str)):
            return math.nan
        try:
            x = float(raw)
        except ValueError:
            return math.nan
        if self.unit == "F":
            return (x - 32.0) * 5.0 / 9.0
        return x * POWER_UNITS.get(self.unit, 1.0)

    def switch_state(self, payload: bytes) -> float:
        """1.0 on, 0.0 off, NaN when the payload says neither."""
        raw = extract(payload, self.field)
        if isinstance(raw, bool):
            return float(raw)
        if isinstance(raw, (int, float)):
            return 1.0 if raw else 0.0
        if isinstance(raw, str):
            return _ON_WORDS.get(raw.strip().lower(), math.nan)
        return math.nan


@dataclass(frozen=True)
class Relay:
    command_topic: str
    payload_on: str
    payload_off: str
    qos: int = 1
    retain: bool = False
    republish_s: float = 60.0
    state: Source | None = None


@dataclass(frozen=True)
class Poll:
    topic: str
    payload: str
    interval_s: float = 30.0


@dataclass(frozen=True)
class HomeAssistant:
    """Where the bridge announces itself to Home Assistant (MQTT discovery) and its own topics."""

    device_id: str
    discovery_prefix: str = "homeassistant"
    device_name: str = "Water heater"
    base_topic: str = ""

    @property
    def base(self) -> str:
        return self.base_topic or f"ewh/{self.device_id}"


@dataclass(frozen=True)
class BridgeConfig:
    broker: Broker
    relay: Relay
    t_backup: Source
    t_top: Source | None = None
    power: Source | None = None
    poll: Poll | None = None
    home_assistant: HomeAssistant | None = None

    def sources(self) -> dict[str, Source]:
        """Measured values by name, without the absent optional ones."""
        named = {"relay_state": self.relay.state, "power": self.power,
                 "t_backup": self.t_backup, "t_top": self.t_top}
        return {name: s for name, s in named.items() if s is not None}


def extract(payload: bytes, field: str | None):
    """The value at the dot path `field` of a JSON payload, or the plain payload; None if absent."""
    try:
        text = payload.decode("utf-8").strip()
    except UnicodeDecodeError:
        return None
    if field is None:
        return text
    try:
        value = json.loads(text)
    except ValueError:
        return None
    for key in field.split("."):
        if isinstance(value, dict) and key in value:
            value = value[key]
        elif isinstance(value, list) and key.isdigit() and int(key) < len(value):
            value = value[int(key)]
        else:
            return None
    return value


class _Section:
    """One mapping of the file, with errors naming `file: path.key`."""

    def __init__(self, origin: str, path: str, data, required: bool = True):
        self.origin, self.path = origin, path
        if data is None and not required:
            data = {}
        if not isinstance(data, dict):
            raise self.error(None, f"must be a mapping, got {type(data).__name__}")
        self.data = data

    def error(self, key: str | None, message: str) -> BridgeConfigError:
        where = self.path if key is None else (f"{self.path}.{key}" if self.path else key)
        return BridgeConfigError(f"{self.origin}: {where}: {message}")

    def get(self, key: str, kind, default=None, required: bool = False):
        if key not in self.data or self.data[key] is None:
            if required:
                raise self.error(key, "required")
            return default
        value = self.data[key]
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind) or (kind in (int, float) and isinstance(value, bool)):
            raise self.error(key, f"must be {kind.__name__}, got {value!r}")
        return value

    def section(self, key: str, required: bool = True) -> "_Section | None":
        if not required and self.data.get(key) is None:
            return None
        if key not in self.data:
            raise self.error(key, "required")
        return _Section(self.origin, f"{self.path}.{key}" if self.path else key, self.data[key])

    def check_keys(self, allowed: set[str]) -> None:
        unknown = sorted(set(self.data) - allowed)
        if unknown:
            raise self.error(None, f"unknown key(s) {unknown}, expected some of {sorted(allowed)}")


def _topic(s: _Section, key: str) -> str:
    topic = s.get(key, str, required=True)
    if not topic or "\0" in topic:
        raise s.error(key, f"not a valid MQTT topic: {topic!r}")
    if "+" in topic or "#" in topic:
        raise s.error(key, f"wildcards are not allowed, name one device's topic: {topic!r}")
    return topic


def _source(s: _Section, units: tuple[str, ...] | None) -> Source:
    s.check_keys({"topic", "field", "unit"} if units else {"topic", "field"})
    unit = ""
    if units:
        unit = s.get("unit", str, required=True)
        if unit not in units:
            raise s.error("unit", f"must be one of {list(units)}, got {unit!r}")
    field = s.get("field", str)
    if field is not None and (not field or any(not part for part in field.split("."))):
        raise s.error("field", f"not a dot path like 'temperature.tC': {field!r}")
    return Source(_topic(s, "topic"), field, unit)


def parse_config(data, origin: str = "<config>") -> BridgeConfig:
    """Validate the loaded YAML mapping; `origin` names the file in errors."""
    root = _Section(origin, "", data)
    root.check_keys({"broker", "relay", "power", "temperatures", "poll", "home_assistant"})

    b = root.section("broker")
    b.check_keys({"host", "port", "client_id", "keepalive_s", "username", "password", "password_file",
                  "tls", "reconnect_min_s", "reconnect_max_s"})
    port = b.get("port", int, 1883)
    if not 0 < port < 65536:
        raise b.error("port", f"must be within 1..65535, got {port}")
    password = b.get("password", str)
    password_file = b.get("password_file", str)
    if password is not None and password_file is not None:
        raise b.error("password_file", "give either password or password_file, not both")
    if password_file is not None:
        try:
            password = Path(password_file).expanduser().read_text().strip()
        except OSError as err:
            raise b.error("password_file", f"cannot read {password_file!r}: {err.strerror}") from None
    username = b.get("username", str)
    if password is not None and username is None:
        raise b.error("username", "required when a password is given")
    tls = None
    t = b.section("tls", required=False)
    if t is not None:
        t.check_keys({"ca_certs", "certfile", "keyfile", "insecure"})
        tls = Tls(t.get("ca_certs", str), t.get("certfile", str), t.get("keyfile", str),
                  t.get("insecure", bool, False))
        for key in ("ca_certs", "certfile", "keyfile"):
            name = getattr(tls, key)
            if name is not None and not Path(name).expanduser().is_file():
                raise t.error(key, f"no such file {name!r}")
        if (tls.certfile is None) != (tls.keyfile is None):
            raise t.error("keyfile", "certfile and keyfile go together")
    keepalive = b.get("keepalive_s", int, 30)
    lo, hi = b.get("reconnect_min_s", float, 1.0), b.get("reconnect_max_s", float, 120.0)
    if keepalive < 5:
        raise b.error("keepalive_s", f"must be >= 5 s, got {keepalive}")
    if not 0 < lo <= hi:
        raise b.error("reconnect_min_s", f"must satisfy 0 < reconnect_min_s <= reconnect_max_s, got {lo}, {hi}")
    broker = Broker(b.get("host", str, required=True), port, b.get("client_id", str, "ewh-bridge"),
                    keepalive, username, password, tls, lo, hi)

    r = root.section("relay")
    r.check_keys({"command_topic", "payload_on", "payload_off", "qos", "retain", "republish_s", "state"})
    qos = r.get("qos", int, 1)
    if qos not in (0, 1, 2):
        raise r.error("qos", f"must be 0, 1 or 2, got {qos}")
    republish_s = r.get("republish_s", float, 60.0)
    if not republish_s > 0:
        raise r.error("republish_s", f"must be > 0, got {republish_s}")
    payload_on, payload_off = r.get("payload_on", str, required=True), r.get("payload_off", str, required=True)
    if payload_on == payload_off:
        raise r.error("payload_off", f"must differ from payload_on ({payload_on!r})")
    state = r.section("state", required=False)
    relay = Relay(_topic(r, "command_topic"), payload_on, payload_off, qos,
                  r.get("retain", bool, False), republish_s,
                  _source(state, None) if state is not None else None)

    p = root.section("power", required=False)
    power = _source(p, tuple(POWER_UNITS)) if p is not None else None
    ts = root.section("temperatures")
    ts.check_keys({"t_backup", "t_top"})
    t_top = ts.section("t_top", required=False)
    poll = None
    q = root.section("poll", required=False)
    if q is not None:
        q.check_keys({"topic", "payload", "interval_s"})
        poll = Poll(_topic(q, "topic"), q.get("payload", str, required=True), q.get("interval_s", float, 30.0))
        if not poll.interval_s > 0:
            raise q.error("interval_s", f"must be > 0, got {poll.interval_s}")
    h = root.section("home_assistant", required=False)
    return BridgeConfig(broker, relay, _source(ts.section("t_backup"), TEMPERATURE_UNITS),
                        _source(t_top, TEMPERATURE_UNITS) if t_top is not None else None, power, poll,
                        _home_assistant(h, broker.client_id) if h is not None else None)


_ID_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-")


def _home_assistant(s: _Section, client_id: str) -> HomeAssistant:
    """Home Assistant's discovery topics allow only [a-zA-Z0-9_-] in node and object ids."""
    s.check_keys({"discovery_prefix", "device_id", "device_name", "base_topic"})
    default_id = "".join(c if c in _ID_CHARS else "_" for c in client_id)
    device_id = s.get("device_id", str, default_id)
    if not device_id or not set(device_id) <= _ID_CHARS:
        raise s.error("device_id", f"only letters, digits, '_' and '-' are allowed, got {device_id!r}")
    prefix = s.get("discovery_prefix", str, "homeassistant")
    if not prefix or set(prefix) & set("+#\0") or prefix.startswith("/") or prefix.endswith("/"):
        raise s.error("discovery_prefix", f"not a topic prefix like 'homeassistant': {prefix!r}")
    base = s.get("base_topic", str, "")
    if base:
        base = _topic(s, "base_topic").rstrip("/")
    return HomeAssistant(device_id, prefix, s.get("device_name", str, "Water heater"), base)


def load_config(path) -> BridgeConfig:
    """Read and validate a bridge YAML file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise BridgeConfigError(f"{path}: cannot read the bridge configuration: {err.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise BridgeConfigError(f"{path}: not valid YAML: {err}") from None
    return parse_config(data, str(path))
