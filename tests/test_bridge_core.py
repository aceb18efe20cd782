"""The MQTT bridge's decisions without MQTT or ROS: what goes to the relay, the ROS records and
Home Assistant for what arrives (ewh_control.hardware.bridge_core)."""

import json
from pathlib import Path

import pytest
import yaml

from ewh_control.hardware import ha_discovery as ha
from ewh_control.hardware.bridge_config import load_config, parse_config
from ewh_control.hardware.bridge_core import PAUSE_RESTORE_S, BridgeCore, Publish
from ewh_control.hardware.failsafe import Failsafe, FailsafeParams, Mode
from ewh_sim.comfort import ComfortBand

ROOT = Path(__file__).resolve().parents[1]
PREFIX = "shellyplus1pm-ewh"
TEMPERATURE, SWITCH = f"{PREFIX}/status/temperature:100", f"{PREFIX}/status/switch:0"
RELAY = f"{PREFIX}/command/switch:0"
PARAMS = FailsafeParams(command_timeout_s=60.0, reading_timeout_s=10.0)


def core(home_assistant: bool = True) -> BridgeCore:
    data = yaml.safe_load((ROOT / "ewh_control/hardware/config/shelly_plus_1pm.yaml").read_text())
    data["broker"] = {"host": "127.0.0.1"}
    if not home_assistant:
        del data["home_assistant"]
    return BridgeCore(parse_config(data), Failsafe(ComfortBand(), PARAMS), "1.2.3")


def published(actions, topic=None) -> list[Publish]:
    return [p for kind, p in actions if kind == "mqtt" and (topic is None or p.topic == topic)]


def of(actions, kind: str) -> list:
    return [p for k, p in actions if k == kind]


def temperature(t_c: float) -> bytes:
    return json.dumps({"id": 100, "tC": t_c}).encode()


def connected(bridge: BridgeCore, mono_s: float = 0.0) -> list:
    return bridge.on_connect(None, mono_s)


def agent_commanding(u: int, home_assistant: bool = True) -> BridgeCore:
    """A connected bridge that got T_b = 50 C and the agent's command `u`, both at wall time 100 s."""
    bridge = core(home_assistant)
    connected(bridge)
    bridge.on_message(TEMPERATURE, temperature(50.0), 100.0)
    bridge.on_command({"stamp_s": 100.0, "u": float(u), "u_policy": float(u), "fallback": 0.0})
    return bridge


def test_a_connect_subscribes_to_the_readings_and_announces_to_home_assistant():
    bridge = core()
    assert of(bridge.on_connect("not authorised", 0.0), "error") == [
        "MQTT broker refused the connection: not authorised"]
    assert not bridge.connected
    actions = connected(bridge)
    conf = bridge.config.home_assistant
    assert bridge.connected and set(of(actions, "subscribe")) == {
        TEMPERATURE, SWITCH, ha.pause_command_topic(conf), ha.birth_topic(conf), ha.state_topic(conf, "agent_paused")}
    online = published(actions, ha.bridge_availability(conf))
    assert [(p.payload, p.retain) for p in online] == [("online", True)]
    assert {p.topic for p in published(actions)} >= set(ha.discovery_messages(bridge.config, "1.2.3"))
    assert bridge.last_will() == Publish(ha.bridge_availability(conf), "offline", retain=True)
    assert bridge.stopping() == [bridge.last_will()]   # a clean stop says offline itself
    plain = core(home_assistant=False)
    assert set(of(plain.on_connect(None, 0.0), "subscribe")) == {SWITCH, TEMPERATURE}
    assert plain.last_will() is None and plain.stopping() == []


def test_readings_become_records_and_the_relay_follows_the_agent_behind_eq10():
    bridge = core(home_assistant=False)
    connected(bridge)
    [state] = of(bridge.on_message(TEMPERATURE, temperature(50.0), 100.0), "state")
    assert state == {"stamp_s": 100.0, "t_top_c": 50.0, "t_bottom_c": 50.0, "t_backup_c": 50.0, "t_mean_c": 50.0}
    bridge.on_command({"stamp_s": 100.0, "u": 1.0, "u_policy": 1.0, "fallback": 0.0})
    actions = bridge.tick(100.5, 1.0)
    [fallback] = of(actions, "fallback")
    assert fallback["mode"] == Mode.AGENT and fallback["t_backup_c"] == 50.0 and fallback["command_age_s"] == 0.5
    assert [p.payload for p in published(actions, RELAY)] == ["on"]
    [heater] = of(actions, "heater")            # the relay state sent changed
    assert heater["u"] == 1 and heater["mode"] == Mode.AGENT
    assert not published(bridge.tick(101.0, 1.5), RELAY)          # sent already
    assert [p.payload for p in published(bridge.tick(160.0, 61.0), RELAY)] == ["on"]   # republish_s 60 s
    bridge.on_message(TEMPERATURE, temperature(56.0), 161.0)     # at T_max Eq. 10 switches off
    assert [p.payload for p in published(bridge.tick(161.0, 62.0), RELAY)] == ["off"]


def test_a_relay_that_reports_another_state_than_sent_is_sent_it_again():
    bridge = agent_commanding(1, home_assistant=False)
    assert published(bridge.tick(100.0, 1.0), RELAY)
    [heater] = of(bridge.on_message(SWITCH, json.dumps({"output": False, "apower": 0.0}).encode(), 100.2), "heater")
    assert heater["relay_on"] == 0.0 and heater["p_ewh_w"] == 0.0
    assert not published(bridge.tick(100.5, 1.5), RELAY)         # too soon: the relay may still switch
    assert [p.payload for p in published(bridge.tick(100.9, 2.1), RELAY)] == ["on"]


def test_nothing_goes_to_the_relay_while_the_broker_is_gone_and_readings_are_asked_for_on_return():
    bridge = core(home_assistant=False)
    connected(bridge)
    [poll] = published(bridge.tick(0.0, 0.0), f"{PREFIX}/command")
    assert poll.payload == "status_update"
    assert not published(bridge.tick(1.0, 1.0), f"{PREFIX}/command")    # every interval_s
    assert "lost MQTT broker 127.0.0.1:1883" in of(bridge.on_disconnect("keepalive timeout"), "warning")[0]
    assert not published(bridge.tick(20.0, 20.0)) and not bridge.stopping()
    connected(bridge, 25.0)
    assert published(bridge.tick(25.0, 25.0), f"{PREFIX}/command")       # at once after a reconnect


def test_the_pause_switch_hands_the_relay_to_the_heater_thermostat_and_home_assistant_sees_why():
    bridge = agent_commanding(0)
    conf = bridge.config.home_assistant
    actions = bridge.tick(100.0, 11.0)
    states = {p.topic: p.payload for p in published(actions) if p.topic.startswith(conf.base)}
    assert states[ha.state_topic(conf, "command_reason")] == "policy"
    assert states[ha.agent_availability(conf)] == "online" and states[ha.state_topic(conf, "t_backup")] == "50.0"
    assert all(p.retain for p in published(actions) if p.topic.startswith(conf.base))
    assert not [p for p in published(bridge.tick(100.5, 11.5)) if p.topic.startswith(conf.base)]  # no change

    assert of(bridge.on_message(ha.pause_command_topic(conf), b"ON", 101.0), "warning") == [
        "agent paused from Home Assistant: the heater's thermostat rules"]
    actions = bridge.tick(101.0, 12.0)
    assert [p.payload for p in published(actions, RELAY)] == ["on"] and of(actions, "fallback")[0]["mode"] == \
        Mode.APPLIANCE_THERMOSTAT
    assert {p.payload for p in published(actions, ha.state_topic(conf, "command_reason"))} == {"paused"}
    # the switch's retained state, arriving after the user's own switching, is not obeyed
    assert bridge.on_message(ha.state_topic(conf, "agent_paused"), b"OFF", 101.5) == [
        ("unsubscribe", ha.state_topic(conf, "agent_paused"))]
    assert bridge.home.paused
    assert of(bridge.on_message(ha.pause_command_topic(conf), b"maybe", 102.0), "warning")[0].startswith(
        "pause switch: expected ON or OFF")
    bridge.on_message(ha.pause_command_topic(conf), b"OFF", 103.0)
    assert [p.payload for p in published(bridge.tick(103.0, 14.0), RELAY)] == ["off"]


def test_the_pause_reaches_the_relay_at_the_next_tick_however_young_the_connection():
    """A pause just after a (re)connect is not held back like a stale-reading fallback (it was,
    for reading_timeout_s: Home Assistant showed "paused" while the relay stayed off)."""
    bridge = core()
    conf = bridge.config.home_assistant
    for mono_s in (0.0, 50.0):                     # the first connect, then after a broker outage
        if mono_s:
            bridge.on_disconnect("broker gone")
            bridge.on_message(ha.pause_command_topic(conf), b"OFF", 140.0)
        connected(bridge, mono_s)
        if not mono_s:  # the broker's retained switch state, as after any earlier run
            bridge.on_message(ha.state_topic(conf, "agent_paused"), b"OFF", 100.0)
        bridge.on_message(TEMPERATURE, temperature(56.0), 100.0 + mono_s)
        relay = published(bridge.tick(100.0 + mono_s, mono_s), RELAY)
        assert [p.payload for p in relay] == ["off"]    # Eq. 10 at T_max, no agent yet
        bridge.on_message(ha.pause_command_topic(conf), b"ON", 100.5 + mono_s)
        relay = published(bridge.tick(100.5 + mono_s, mono_s + 0.5), RELAY)   # 0.5 s << reading_timeout_s
        assert [p.payload for p in relay] == ["on"]


@pytest.mark.parametrize("retained", [b"ON", None])
def test_until_the_pause_is_known_a_new_connection_holds_the_relay_for_a_moment(retained):
    """The agent's command (off) comes before the switch's retained state: nothing goes to the
    relay or Home Assistant until the state comes (paused: on) or PAUSE_RESTORE_S passes (none
    retained: the agent's off); the relay never flips off and back on."""
    bridge = agent_commanding(0)
    conf = bridge.config.home_assistant
    assert published(bridge.tick(100.0, 0.2)) == []
    if retained is not None:
        bridge.on_message(ha.state_topic(conf, "agent_paused"), retained, 100.3)
        actions = bridge.tick(100.3, 0.3)
        assert [p.payload for p in published(actions, RELAY)] == ["on"]
        assert {p.payload for p in published(actions, ha.state_topic(conf, "relay_command"))} == {"ON"}
    else:
        assert published(bridge.tick(100.9, 0.9)) == []
        assert [p.payload for p in published(bridge.tick(101.0, PAUSE_RESTORE_S), RELAY)] == ["off"]


def test_a_restarted_bridge_takes_the_pause_from_the_retained_switch_state():
    bridge = core()
    conf = bridge.config.home_assistant
    connected(bridge)
    bridge.on_message(ha.state_topic(conf, "agent_paused"), b"ON", 1.0)
    assert bridge.home.paused
    assert [p.payload for p in published(bridge.tick(1.0, 0.5), RELAY)] == ["on"]   # at once, no reading yet
    assert ha.state_topic(conf, "agent_paused") not in of(connected(bridge, 5.0), "subscribe")


def test_home_assistant_gets_every_state_again_after_its_restart_and_sees_a_silent_agent_offline():
    bridge = agent_commanding(0)
    conf = bridge.config.home_assistant
    bridge.tick(100.0, 11.0)
    again = bridge.on_message(ha.birth_topic(conf), b"online", 101.0)
    assert {p.topic for p in published(again)} >= set(ha.discovery_messages(bridge.config, "1.2.3"))
    assert ha.state_topic(conf, "t_backup") in {p.topic for p in published(bridge.tick(101.0, 12.0))}
    assert bridge.on_message(ha.birth_topic(conf), b"offline", 102.0) == []
    late = {p.topic: p.payload for p in published(bridge.tick(161.0, 72.0))}   # command 61 s old
    assert late[ha.agent_availability(conf)] == "offline"
    assert late[ha.state_topic(conf, "command_reason")] == "fail-safe"


# --- the virtual heater's device side (ewh_control.hardware.virtual_heater) ----------------------

def test_the_virtual_heater_publishes_what_the_bridge_reads_in_each_configs_fields_and_units():
    from ewh_control.hardware.virtual_heater import Device

    for name in ("shelly_plus_1pm.yaml", "home_assistant.yaml", "virtual_heater.yaml"):
        data = yaml.safe_load((ROOT / "ewh_control/hardware/config" / name).read_text())
        data["broker"] = {"host": "127.0.0.1"}
        config = parse_config(data)
        statuses = Device(config).statuses({"relay_state": 1, "power": 2400.0, "t_backup": 51.26, "t_top": 53.0})
        bridge = BridgeCore(config, Failsafe(ComfortBand(), PARAMS))
        records = [r for topic, payload in statuses.items() for r in bridge.on_message(topic, payload, 10.0)]
        state, heater = of(records, "state")[-1], of(records, "heater")[-1]
        assert (state["t_backup_c"], heater["relay_on"], heater["p_ewh_w"]) == (51.3, 1.0, 2400.0), name
        assert state["t_top_c"] == (53.0 if config.t_top is not None else 51.3), name
    data["temperatures"]["t_top"] = {"topic": "x/probes", "field": "sensors.1.tF", "unit": "F"}
    data["power"] = {"topic": "x/probes", "field": "sensors.0.p", "unit": "kW"}
    statuses = Device(parse_config(data)).statuses({"relay_state": 0, "power": 1500.0, "t_backup": 50.0,
                                                    "t_top": 60.0})
    assert json.loads(statuses["x/probes"]) == {"sensors": [{"p": 1.5}, {"tF": 140.0}]}
    data["power"] = {"topic": "x/probes", "unit": "kW"}    # a plain number where a JSON document goes
    with pytest.raises(ValueError, match="x/probes"):
        Device(parse_config(data))


def test_the_virtual_heater_obeys_the_relay_commands_and_the_poll_and_plays_the_shipped_shelly():
    from ewh_control.hardware.virtual_heater import Device

    def device(name):
        data = yaml.safe_load((ROOT / "ewh_control/hardware/config" / name).read_text())
        data["broker"] = {"host": "127.0.0.1"}
        return data, Device(parse_config(data))

    shelly, virtual = device("shelly_plus_1pm.yaml"), device("virtual_heater.yaml")
    assert {k: v for k, v in virtual[0].items() if k in ("relay", "power", "temperatures", "poll")} == {
        k: v for k, v in shelly[0].items() if k in ("relay", "power", "temperatures", "poll")}
    as_shipped = load_config(ROOT / "ewh_control/hardware/config/virtual_heater.yaml").broker
    assert (as_shipped.host, as_shipped.port, as_shipped.username, as_shipped.tls) == ("127.0.0.1", 1883, None, None)
    d = virtual[1]
    assert d.subscriptions() == [RELAY, f"{PREFIX}/command"]
    assert [d.command(RELAY, b"on"), d.command(RELAY, b"off\n"), d.command(RELAY, b"toggle"),
            d.command(f"{PREFIX}/command", b"status_update"), d.command(TEMPERATURE, b"on")] == [
        "on", "off", None, "poll", None]


def test_the_virtual_heaters_draws_add_up_to_the_daily_volume_across_weeks():
    from ewh_control.hardware.virtual_heater import WEEK_S, Draws

    steady = Draws(0.0, 190.0, 36.0, seed=0)
    assert steady.litres(0.0, 100.0) == 1.0
    profile = Draws(1_700_000_000.0, 190.0, None, seed=3)
    t = 1_700_000_000.0
    assert abs(profile.litres(t, t + WEEK_S) - 7 * 190.0) < 1e-6
    a, b, c = t + WEEK_S - 1000.0, t + WEEK_S + 10.0, t + 2 * WEEK_S + 5.0
    assert abs(profile.litres(a, b) + profile.litres(b, c) - profile.litres(a, c)) < 1e-6
    assert all(profile.litres(x, x + 30.0) >= 0.0 for x in range(int(t), int(t) + 86400, 3000))
