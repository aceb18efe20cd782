"""Home Assistant MQTT discovery for the bridge: which entities, their config payloads, their
state payloads (pure: no MQTT, no ROS; the bridge publishes what this returns).

One device, `home_assistant.device_id` of the bridge YAML, with stable unique ids
`<device_id>_<key>`. Config payloads go retained to
`<discovery_prefix>/<component>/<device_id>/<key>/config`; states to `<base>/<key>/state`
(retained, so Home Assistant shows the last value after its own restart), where `<base>` is
`home_assistant.base_topic` (default `ewh/<device_id>`).

Availability: `<base>/bridge/availability` is "online" while the bridge is connected, and the
broker publishes "offline" (the bridge's MQTT last will) when the bridge dies; the bridge sends
"offline" itself when it stops. `<base>/agent/availability` is "online" while the agent's
command is fresh (younger than the fail-safe's `command_timeout_s`), else "offline". Every
entity needs the bridge; the agent's own command also needs the agent.

The pause switch (`<base>/agent_paused/set`, ON/OFF) hands the heater to its own thermostat:
the bridge keeps the relay on and ignores the agent until switched off again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ewh_control.hardware.bridge_config import BridgeConfig, HomeAssistant
from ewh_control.hardware.failsafe import Mode

ONLINE, OFFLINE = "online", "offline"
ON, OFF = "ON", "OFF"
REASONS = ("policy", "backup", "fail-safe", "paused")
MODES = tuple(m.name.lower() for m in Mode)


@dataclass(frozen=True)
class Entity:
    """One Home Assistant entity: `key` names its topics and unique id; `config` holds the
    component's own discovery fields (device class, unit, ...); `decimals` rounds numbers."""

    key: str
    component: str          # sensor | binary_sensor | switch
    name: str
    config: dict = field(default_factory=dict)
    needs_agent: bool = False
    decimals: int | None = None


def bridge_availability(ha: HomeAssistant) -> str:
    return f"{ha.base}/bridge/availability"


def agent_availability(ha: HomeAssistant) -> str:
    return f"{ha.base}/agent/availability"


def state_topic(ha: HomeAssistant, key: str) -> str:
    return f"{ha.base}/{key}/state"


def pause_command_topic(ha: HomeAssistant) -> str:
    return f"{ha.base}/agent_paused/set"


def discovery_topic(ha: HomeAssistant, entity: Entity) -> str:
    return f"{ha.discovery_prefix}/{entity.component}/{ha.device_id}/{entity.key}/config"


def birth_topic(ha: HomeAssistant) -> str:
    """Home Assistant publishes "online" here when it starts: the bridge announces itself again."""
    return f"{ha.discovery_prefix}/status"


def _temperature(key: str, name: str) -> Entity:
    return Entity(key, "sensor", name, {"device_class": "temperature", "unit_of_measurement": "°C",
                                        "state_class": "measurement"}, decimals=1)


def _kw(key: str, name: str) -> Entity:
    return Entity(key, "sensor", name, {"device_class": "power", "unit_of_measurement": "kW",
                                        "state_class": "measurement"}, decimals=3)


def entities(config: BridgeConfig) -> list[Entity]:
    """The entities this bridge configuration can feed (t_top and power only when configured)."""
    out = [_temperature("t_backup", "Tank temperature (mid-height)")]
    if config.t_top is not None:
        out.append(_temperature("t_top", "Tank temperature (top)"))
    if config.power is not None:
        out.append(Entity("element_power", "sensor", "Element power",
                          {"device_class": "power", "unit_of_measurement": "W",
                           "state_class": "measurement"}, decimals=0))
    out += [
        Entity("relay_command", "binary_sensor", "Heater command",
               {"device_class": "power", "payload_on": ON, "payload_off": OFF}),
        Entity("agent_command", "binary_sensor", "Agent command",
               {"device_class": "power", "payload_on": ON, "payload_off": OFF}, needs_agent=True),
        Entity("command_reason", "sensor", "Command reason", {"device_class": "enum", "options": list(REASONS)}),
        Entity("failsafe_mode", "sensor", "Fail-safe mode", {"device_class": "enum", "options": list(MODES)}),
        Entity("agent_running", "binary_sensor", "Agent",
               {"device_class": "running", "payload_on": ONLINE, "payload_off": OFFLINE}),
        _kw("month_peak", "Month peak"),
        _kw("mmp", "Mean monthly peak (MMP)"),
        Entity("bill", "sensor", "Bill to date", {"device_class": "monetary", "unit_of_measurement": "EUR",
                                                  "state_class": "total"}, decimals=2),
        Entity("agent_paused", "switch", "Pause agent (heater thermostat rules)",
               {"payload_on": ON, "payload_off": OFF, "state_on": ON, "state_off": OFF,
                "icon": "mdi:pause-circle"}),
    ]
    return out


def discovery_messages(config: BridgeConfig, sw_version: str) -> dict[str, dict]:
    """Discovery topic -> config payload of every entity (publish retained, QoS 1)."""
    ha = config.home_assistant
    device = {"identifiers": [f"ewh_control_{ha.device_id}"], "name": ha.device_name,
              "manufacturer": "ewh_control", "model": "Capacity-tariff water heater controller",
              "sw_version": sw_version}
    out = {}
    for e in entities(config):
        availability = [{"topic": bridge_availability(ha)}]
        if e.needs_agent:
            availability.append({"topic": agent_availability(ha)})
        payload = {"name": e.name, "unique_id": f"{ha.device_id}_{e.key}",
                   "device": device,
                   "origin": {"name": "ewh_control", "sw_version": sw_version},
                   "availability": availability, "availability_mode": "all",
                   "state_topic": (agent_availability(ha) if e.key == "agent_running"
                                   else state_topic(ha, e.key)),
                   **e.config}
        if e.component == "switch":
            payload["command_topic"] = pause_command_topic(ha)
        out[discovery_topic(ha, e)] = payload
    return out


def state_payload(entity: Entity, value) -> str | None:
    """The state text for `value` (number, bool, or text); None when there is nothing to show."""
    if entity.component in ("binary_sensor", "switch"):
        if isinstance(value, str):
            return value
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            return None
        return ON if value else OFF
    if isinstance(value, str):
        return value
    if value is None or not math.isfinite(value):
        return None
    return f"{value:.{entity.decimals}f}" if entity.decimals is not None else repr(float(value))


def command_reason(paused: bool, mode: Mode, relay_u: int, command: dict | None) -> str:
    """Who decided the relay command: the agent's policy, a backup (the agent's Eq. 10 or the
    bridge's, on a fresher reading), a fail-safe of the bridge, or the user's pause switch."""
    if paused:
        return "paused"
    if mode != Mode.AGENT or command is None or command["fallback"] != 0.0:
        return "fail-safe"
    if int(command["u"]) != int(command["u_policy"]) or int(command["u"]) != relay_u:
        return "backup"
    return "policy"


def parse_switch(payload: bytes) -> bool | None:
    """The pause switch's ON/OFF (as Home Assistant sends it); None for anything else."""
    text = payload.decode("utf-8", "replace").strip().upper()
    return {ON: True, OFF: False}.get(text)
