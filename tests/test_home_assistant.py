"""Home Assistant MQTT discovery of the bridge, checked against Home Assistant's documented fields.

The schema below is transcribed from Home Assistant's documentation, not from the bridge:
- MQTT discovery (home-assistant.io/integrations/mqtt/#mqtt-discovery): topic
  `<discovery_prefix>/<component>/[<node_id>/]<object_id>/config`, ids of [a-zA-Z0-9_-];
  `device` needs `identifiers` or `connections`; `availability` entries need `topic`,
  `availability_mode` is all|any|latest, payloads default to online/offline.
- MQTT sensor, binary sensor and switch pages (integrations/sensor.mqtt, binary_sensor.mqtt,
  switch.mqtt): required `state_topic` (sensor, binary sensor) and `command_topic` (switch);
  binary sensor and switch payloads default to ON/OFF, a switch's state_on/state_off to its
  payload_on/payload_off.
- Sensor device classes (integrations/sensor#device-class) and their units; a monetary sensor
  takes state class total (or none), an enum sensor needs `options` and takes neither unit nor
  state class.
"""

import json
import re
import signal
import threading
import time
from pathlib import Path

import paho.mqtt.client as mqtt
import pytest
import yaml

from ewh_control.hardware import ha_discovery as ha
from ewh_control.hardware.bridge_config import BridgeConfigError, parse_config
from ewh_control.hardware.failsafe import Mode

COMMON_KEYS = {"name", "unique_id", "device", "origin", "availability", "availability_mode",
               "availability_topic", "payload_available", "payload_not_available", "icon",
               "entity_category", "enabled_by_default", "json_attributes_topic", "qos", "encoding",
               "value_template", "default_entity_id", "entity_picture"}
COMPONENT_KEYS = {
    "sensor": {"state_topic", "device_class", "unit_of_measurement", "state_class", "options",
               "expire_after", "force_update", "suggested_display_precision", "last_reset_value_template"},
    "binary_sensor": {"state_topic", "device_class", "payload_on", "payload_off", "expire_after",
                      "force_update", "off_delay"},
    "switch": {"command_topic", "state_topic", "payload_on", "payload_off", "state_on", "state_off",
               "optimistic", "retain", "device_class", "command_template"},
}
REQUIRED = {"sensor": {"state_topic"}, "binary_sensor": {"state_topic"}, "switch": {"command_topic"}}
SENSOR_UNITS = {"temperature": {"°C", "°F", "K"}, "power": {"mW", "W", "kW", "MW", "GW", "TW", "BTU/h"},
                "energy": {"Wh", "kWh", "MWh", "GJ", "MJ"}}
SENSOR_STATE_CLASSES = {"temperature": {"measurement"}, "power": {"measurement"},
                        "energy": {"total", "total_increasing"}, "monetary": {"total"}}
BINARY_SENSOR_CLASSES = {"battery", "battery_charging", "carbon_monoxide", "cold", "connectivity", "door",
                         "garage_door", "gas", "heat", "light", "lock", "moisture", "motion", "moving",
                         "occupancy", "opening", "plug", "power", "presence", "problem", "running",
                         "safety", "smoke", "sound", "tamper", "update", "vibration", "window"}
SWITCH_CLASSES = {"outlet", "switch"}
ISO_4217 = re.compile(r"^[A-Z]{3}$")
ID = re.compile(r"^[a-zA-Z0-9_-]+$")
ROOT = Path(__file__).resolve().parents[1]


def check_discovery(topic: str, payload: dict, prefix: str) -> str:
    """Every documented rule above for one config message; returns its component."""
    parts = topic.split("/")
    assert parts[0] == prefix and parts[-1] == "config" and len(parts) in (4, 5), topic
    component = parts[1]
    assert component in COMPONENT_KEYS, topic
    assert all(ID.match(p) for p in parts[2:-1]), topic
    assert not set(payload) - COMMON_KEYS - COMPONENT_KEYS[component], (topic, set(payload))
    assert REQUIRED[component] <= set(payload), topic
    assert payload["unique_id"] and payload["name"]
    device = payload["device"]
    assert device.get("identifiers") or device.get("connections"), topic
    assert payload.get("availability_mode", "latest") in ("all", "any", "latest")
    assert all("topic" in a for a in payload.get("availability", [])), topic
    dc = payload.get("device_class")
    if component == "sensor":
        unit, state_class = payload.get("unit_of_measurement"), payload.get("state_class")
        if dc == "enum":
            assert payload["options"] and unit is None and state_class is None, topic
        elif dc == "monetary":
            assert ISO_4217.match(unit), topic
        elif dc is not None:
            assert unit in SENSOR_UNITS[dc], (topic, dc, unit)
        if state_class is not None:
            assert state_class in SENSOR_STATE_CLASSES[dc], (topic, dc, state_class)
        assert "options" not in payload or dc == "enum"
    elif component == "binary_sensor":
        assert dc is None or dc in BINARY_SENSOR_CLASSES, (topic, dc)
    else:
        assert dc is None or dc in SWITCH_CLASSES, (topic, dc)
    return component


def check_state(config: dict, payload: str) -> None:
    """A state payload as Home Assistant would accept it for this entity."""
    component = config["_component"]
    if component == "binary_sensor":
        assert payload in (config.get("payload_on", "ON"), config.get("payload_off", "OFF")), (config, payload)
    elif component == "switch":
        on, off = config.get("payload_on", "ON"), config.get("payload_off", "OFF")
        assert payload in (config.get("state_on", on), config.get("state_off", off)), (config, payload)
    elif config.get("device_class") == "enum":
        assert payload in config["options"], (config, payload)
    else:
        float(payload)


# --- unit tests of the pure module -------------------------------------------------------------

def shelly_config(**home_assistant) -> dict:
    data = yaml.safe_load((ROOT / "ewh_control/hardware/config/shelly_plus_1pm.yaml").read_text())
    data["broker"] = {"host": "127.0.0.1"}
    if home_assistant:
        data["home_assistant"] = home_assistant
    return data


def test_discovery_payloads_follow_the_documented_schema_and_keep_stable_unique_ids():
    for data in (shelly_config(device_id="boiler"), shelly_config(device_id="boiler", discovery_prefix="ha")):
        data["temperatures"]["t_top"] = {"topic": "x/top", "unit": "C"}
        config = parse_config(data)
        messages = ha.discovery_messages(config, "1.2.3")
        components = [check_discovery(t, p, config.home_assistant.discovery_prefix) for t, p in messages.items()]
        assert set(components) == {"sensor", "binary_sensor", "switch"}
        ids = [p["unique_id"] for p in messages.values()]
        assert len(ids) == len(set(ids)) and all(i.startswith("boiler_") for i in ids)
        assert {p["device"]["identifiers"][0] for p in messages.values()} == {"ewh_control_boiler"}
        assert messages == ha.discovery_messages(parse_config(data), "1.2.3")   # stable
    keys = {e.key for e in ha.entities(parse_config(shelly_config()))}
    assert "t_top" not in keys and {"t_backup", "element_power", "bill", "mmp", "month_peak"} <= keys
    no_power = shelly_config()
    del no_power["power"]
    assert "element_power" not in {e.key for e in ha.entities(parse_config(no_power))}


def test_home_assistant_section_defaults_and_errors():
    config = parse_config(shelly_config(discovery_prefix="homeassistant")).home_assistant
    assert (config.device_id, config.base) == ("ewh-bridge", "ewh/ewh-bridge")   # from client_id
    assert parse_config(shelly_config(base_topic="home/boiler/")).home_assistant.base == "home/boiler"
    assert parse_config({k: v for k, v in shelly_config().items() if k != "home_assistant"}).home_assistant is None
    for bad, named in (({"device_id": "my boiler"}, "home_assistant.device_id"),
                       ({"discovery_prefix": "ha/#"}, "home_assistant.discovery_prefix"),
                       ({"color": "red"}, "unknown key")):
        with pytest.raises(BridgeConfigError, match=re.escape(named)):
            parse_config(shelly_config(**bad), "heater.yaml")


def test_command_reason_and_state_payloads():
    cmd = {"u": 1.0, "u_policy": 1.0, "fallback": 0.0}
    assert ha.command_reason(False, Mode.AGENT, 1, cmd) == "policy"
    assert ha.command_reason(False, Mode.AGENT, 1, {**cmd, "u_policy": 0.0}) == "backup"   # agent's H
    assert ha.command_reason(False, Mode.AGENT, 0, cmd) == "backup"        # the bridge's Eq. 10
    assert ha.command_reason(False, Mode.AGENT, 0, {**cmd, "fallback": 1.0}) == "fail-safe"
    assert ha.command_reason(False, Mode.LOCAL_HYSTERESIS, 1, cmd) == "fail-safe"
    assert ha.command_reason(False, Mode.AGENT, 1, None) == "fail-safe"
    assert ha.command_reason(True, Mode.AGENT, 1, cmd) == "paused"
    by_key = {e.key: e for e in ha.entities(parse_config(shelly_config()))}
    assert ha.state_payload(by_key["t_backup"], 51.26) == "51.3"
    assert ha.state_payload(by_key["bill"], 123.456) == "123.46"
    assert ha.state_payload(by_key["t_backup"], float("nan")) is None
    assert ha.state_payload(by_key["relay_command"], 1) == "ON"
    assert ha.state_payload(by_key["agent_paused"], False) == "OFF"
    assert ha.parse_switch(b" on\n") is True and ha.parse_switch(b"maybe") is None


# --- the bridge against a real mosquitto --------------------------------------------------------

class HomeAssistantClient:
    """What Home Assistant's MQTT integration would see: every message under the discovery
    prefix and the bridge's base topic (the latest payload per topic)."""

    def __init__(self, broker, prefix: str, base: str):
        self.lock = threading.Lock()
        self.latest: dict[str, str] = {}
        self.history: list[tuple[str, str]] = []
        self.connected_at: list[int] = []   # len(history) at each connect
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="test-home-assistant")
        self.client.username_pw_set(broker.user, broker.password)
        self.client.reconnect_delay_set(0.1, 0.5)
        self.client.on_connect = self.on_connect
        self.client.on_message = self.on_message
        self.subscriptions = (prefix, base)
        self.client.connect("127.0.0.1", broker.port)
        self.client.loop_start()

    def on_connect(self, client, userdata, flags, reason, properties):
        with self.lock:
            self.connected_at.append(len(self.history))
        for topic in self.subscriptions:
            client.subscribe(f"{topic}/#", qos=1)

    def on_message(self, client, userdata, msg):
        with self.lock:
            self.latest[msg.topic] = msg.payload.decode()
            self.history.append((msg.topic, msg.payload.decode()))

    def get(self, topic: str) -> str | None:
        with self.lock:
            return self.latest.get(topic)

    def close(self):
        self.client.disconnect()
        self.client.loop_stop()


def test_bridge_announces_itself_to_home_assistant_and_honours_the_pause_switch(
        ros_domain, dds_shm_cleanup, tmp_path, mqtt_broker, bridge_yaml, mqtt_heater, processes):
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node

    from msg_schemas.contract import EWH_COMMAND, TARIFF
    from msg_schemas.convert import to_msg
    from msg_schemas.hardware import live
    from msg_schemas.rosnode import record_publisher

    broker = mqtt_broker()
    data = shelly_config()
    path = bridge_yaml(broker, data)
    conf = parse_config(data).home_assistant
    base = conf.base
    heater = mqtt_heater(broker, draw_l_per_h=0.0, t_init_c=50.0)
    home = HomeAssistantClient(broker, conf.discovery_prefix, base)
    log = tmp_path / "bridge.log"
    bridge_params = (f"config:={path}", "tick_s:=0.05", "command_timeout_s:=2.0",
                     "reading_timeout_s:=2.0")
    bridge = processes.node("ewh_control.hardware.mqtt_bridge", log, *bridge_params)
    rclpy.init()
    probe = Node("agent_and_tariff_stand_in")
    command_pub, tariff_pub = record_publisher(probe, live(EWH_COMMAND)), record_publisher(probe, TARIFF)
    executor = EventsExecutor()
    executor.add_node(probe)
    command = {"u": 0.0, "u_policy": 0.0}    # what the stand-in agent sends; None: silent
    last_sent = [0.0]

    def wait_for(what, predicate, timeout_s=15.0):
        deadline = time.monotonic() + timeout_s
        while not predicate():
            assert time.monotonic() < deadline, f"timed out waiting for {what}\n{log.read_text()}"
            executor.spin_once(timeout_sec=0.02)
            if command and time.monotonic() - last_sent[0] > 0.2:
                command_pub.publish(to_msg(live(EWH_COMMAND), {"stamp_s": time.time(), "fallback": 0.0, **command}))
                last_sent[0] = time.monotonic()

    def state(key):
        return home.get(ha.state_topic(conf, key))

    try:
        expected = set(ha.discovery_messages(parse_config(data), "any"))
        wait_for("every discovery message", lambda: expected <= set(home.latest))
        configs = {}
        for topic in expected:
            payload = json.loads(home.get(topic))
            payload["_component"] = check_discovery(topic, payload, conf.discovery_prefix)
            configs[topic] = payload
        wait_for("the agent's command at the relay, reason policy",
                 lambda: heater.relay == 0 and heater.commands > 0 and state("command_reason") == "policy")
        tariff_pub.publish(to_msg(TARIFF, {"stamp_s": time.time(), "month_peak_kw": 3.2, "mmp_kw": 2.9,
                                           "bill_eur": 123.456, "offtake_kwh": 10.0,
                                           "self_consumption_ratio": 0.2}))
        wait_for("the tariff",
                 lambda: (state("month_peak"), state("mmp"), state("bill")) == ("3.200", "2.900", "123.46"))
        wait_for("temperature and power", lambda: state("t_backup") and state("element_power"))
        assert abs(float(state("t_backup")) - heater.log[-1][1]) < 1.0
        for payload in configs.values():      # every topic Home Assistant was told about carries data
            for topic in [payload.get("state_topic")] + [a["topic"] for a in payload["availability"]]:
                wait_for(f"a message on {topic}", lambda: home.get(topic) is not None, 5)
            check_state(payload, home.get(payload["state_topic"]))
            for a in payload["availability"]:
                assert home.get(a["topic"]) == a.get("payload_available", "online")
        assert state("agent_paused") == "OFF" and state("agent_command") == "OFF"
        n = len(home.history)                        # Home Assistant restarts: announce again
        home.client.publish(ha.birth_topic(conf), "online", qos=1)
        wait_for("the discovery again", lambda: expected <= {topic for topic, _ in home.history[n:]})

        switch = next(p for p in configs.values() if p["_component"] == "switch")
        home.client.publish(switch["command_topic"], switch.get("payload_on", "ON"), qos=1)
        wait_for("the paused relay on", lambda: heater.relay == 1 and state("command_reason") == "paused")
        # each state has its own topic and the bridge's tick: wait for it, do not race it
        wait_for("the switch's state on", lambda: state("agent_paused") == switch.get("state_on", "ON")
                 and state("relay_command") == "ON", 5)
        home.client.publish(switch["command_topic"], switch.get("payload_off", "OFF"), qos=1)
        wait_for("the agent's command again", lambda: heater.relay == 0 and state("command_reason") == "policy")
        wait_for("the switch's state off", lambda: state("agent_paused") == "OFF", 5)

        command.update(u=1.0, u_policy=0.0)         # the agent's own backup (Eq. 10) overrode its policy
        wait_for("reason backup", lambda: heater.relay == 1 and state("command_reason") == "backup")
        command.clear()                              # the agent stops
        wait_for("the agent offline", lambda: home.get(ha.agent_availability(conf)) == "offline"
                 and state("command_reason") == "fail-safe")
        agent_only = [p for p in configs.values() if ha.agent_availability(conf) in
                      [a["topic"] for a in p["availability"]]]
        assert [p["unique_id"] for p in agent_only] == [f"{conf.device_id}_agent_command"]

        # the pause survives a bridge restart (retained switch state); a clean stop says offline
        command.update(u=0.0, u_policy=0.0)
        wait_for("relay off", lambda: heater.relay == 0 and state("command_reason") == "policy")
        home.client.publish(switch["command_topic"], "ON", qos=1)
        wait_for("paused", lambda: state("agent_paused") == "ON" and heater.relay == 1)
        bridge.send_signal(signal.SIGINT)
        bridge.wait(timeout=15)
        assert home.get(ha.bridge_availability(conf)) == "offline"
        n = len(home.history)
        bridge = processes.node("ewh_control.hardware.mqtt_bridge", log, *bridge_params)
        wait_for("the restarted bridge online and still paused", lambda: (
            (ha.bridge_availability(conf), "online") in home.history[n:]
            and (ha.state_topic(conf, "command_reason"), "paused") in home.history[n:]))
        # the restarted bridge has taken the agent's command (u = 0) and still keeps the relay on
        wait_for("the agent's command at the restarted bridge", lambda: {
            (ha.agent_availability(conf), "online"), (ha.state_topic(conf, "agent_command"), "OFF")}
            <= set(home.history[n:]))
        relay_states = [p for t, p in home.history[n:] if t == ha.state_topic(conf, "relay_command")]
        assert relay_states and set(relay_states) == {"ON"}, relay_states
        assert heater.relay == 1 and state("agent_paused") == "ON"

        n = len(home.history)
        bridge.send_signal(signal.SIGKILL)          # no goodbye: the broker sends the last will
        bridge.wait(timeout=10)
        wait_for("the last will", lambda: (ha.bridge_availability(conf), "offline") in home.history[n:], 10)
    finally:
        processes.stop(bridge)
        probe.destroy_node()
        rclpy.try_shutdown()
        heater.close()
        home.close()
        broker.stop()
    text = log.read_text()
    assert "agent paused from Home Assistant" in text and "Traceback" not in text


def test_the_pause_reaches_the_relay_at_once_after_a_start_and_after_a_reconnect(
        ros_domain, tmp_path, mqtt_broker, bridge_yaml, mqtt_heater, processes):
    """Home Assistant's pause, switched on just after the bridge connected and again just after the
    broker came back, sends the relay on at the bridge's next tick (it waited reading_timeout_s,
    120 s, left at its default here, after each connect). No agent: the bridge's own Eq. 10 keeps
    the 56 C tank off until the pause. The latencies are printed (pytest -s), not asserted."""
    broker = mqtt_broker()
    data = shelly_config()
    conf = parse_config(data).home_assistant
    heater = mqtt_heater(broker, draw_l_per_h=0.0, t_init_c=56.0)
    home = HomeAssistantClient(broker, conf.discovery_prefix, conf.base)
    log = tmp_path / "bridge.log"
    bridge = processes.node("ewh_control.hardware.mqtt_bridge", log, f"config:={bridge_yaml(broker, data)}")

    def wait_for(what, predicate, timeout_s=60.0):
        deadline = time.monotonic() + timeout_s
        while not predicate():
            assert time.monotonic() < deadline, f"timed out waiting for {what}\n{log.read_text()}"
            time.sleep(0.01)

    def relay_since(t0: float, word: str) -> float | None:
        return next((t for t, w in heater.received if t >= t0 and w == word), None)

    def switch(word: str, relay: str) -> float:
        """Seconds from Home Assistant's command to the relay command it causes."""
        t0 = time.monotonic()
        home.client.publish(ha.pause_command_topic(conf), word, qos=1)
        wait_for(f"relay {relay} after pause {word} (well before reading_timeout_s)",
                 lambda: relay_since(t0, relay) is not None, 20.0)
        return relay_since(t0, relay) - t0

    latencies = {}
    wait_for("the bridge's Eq. 10 at T_max: relay off", lambda: relay_since(0.0, "off") is not None)
    latencies["after the bridge's start"] = switch("ON", "on")
    switch("OFF", "off")
    broker.stop()
    broker.start()   # empty, so each "online" Home Assistant gets now is an announcement of the bridge
    wait_for("every client back on the broker", lambda: heater.subscribed >= 2 and len(home.connected_at) >= 2)

    def announcements() -> int:
        online = (ha.bridge_availability(conf), "online")
        return home.history[home.connected_at[1]:].count(online)

    # Home Assistant's birth message until the bridge answers it: then it has subscribed again
    # (to the pause before the birth topic; its first "online" goes out before it subscribes, and
    # what paho re-sends on a reconnect, before the bridge has seen it, may be a state)
    deadline = time.monotonic() + 60
    while announcements() < 2:
        assert time.monotonic() < deadline, f"the bridge does not answer Home Assistant's birth\n{log.read_text()}"
        home.client.publish(ha.birth_topic(conf), "online", qos=1)
        answered_by = time.monotonic() + 1.0
        while announcements() < 2 and time.monotonic() < answered_by:
            time.sleep(0.01)
    latencies["after the broker came back"] = switch("ON", "on")
    processes.stop(bridge)
    home.close()
    print("pause -> relay command: " + ", ".join(f"{k} {v:.2f} s" for k, v in latencies.items()))
    assert "Traceback" not in log.read_text()
