"""Pure rules of the hardware layer: fail-safe, bridge YAML, state file, wall-clock periods."""

import math
import os
import subprocess
import sys
from datetime import datetime
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pytest
import yaml

from ewh_control.agent import state_store
from ewh_control.hardware.bridge_config import BridgeConfigError, load_config, parse_config
from ewh_control.hardware.failsafe import Failsafe, FailsafeParams, Mode, Output, RelayLink, legionella_window_start
from ewh_sim.comfort import ComfortBand
from msg_schemas.wallclock import HeldSignal, check_period, period_start

ROOT = Path(__file__).resolve().parents[1]
BAND = ComfortBand()               # 45 .. 55 C
PARAMS = FailsafeParams(command_timeout_s=60.0, reading_timeout_s=10.0, hot_hold_s=100.0)
BRUSSELS = ZoneInfo("Europe/Brussels")


def test_hardware_core_imports_no_rclpy_and_no_paho():
    modules = ["ewh_control.hardware.failsafe", "ewh_control.hardware.bridge_config",
               "ewh_control.hardware.bridge_core", "ewh_control.agent.state_store", "msg_schemas.wallclock",
               "ewh_control.hardware.p1", "tariff_monitor.live", "ewh_control.hardware.mqtt_client",
               "ewh_control.hardware.virtual_heater"]   # paho only once a client is made
    code = f"import sys; import {', '.join(modules)}; print('rclpy' in sys.modules or 'paho' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "False"


# --- fail-safe rules ---

def test_fresh_reading_and_command_agent_rules_behind_eq10():
    f = Failsafe(BAND, PARAMS)
    out = f.step(100.0, (99.0, 50.0), (90.0, 1, False))
    assert (out.u, out.mode, out.reason) == (1, Mode.AGENT, "")
    assert f.step(100.0, (99.0, 50.0), (90.0, 0, False)).u == 0
    assert f.step(100.0, (99.0, 56.0), (90.0, 1, False)).u == 0          # Eq. 10: never above T_max
    out = f.step(100.0, (99.0, 44.0), (90.0, 0, False))
    assert (out.u, out.mode) == (1, Mode.AGENT)                    # Eq. 10: always below T_min


def test_an_eq10_override_holds_until_the_next_agent_command():
    f = Failsafe(BAND, PARAMS)
    assert f.step(1.0, (1.0, 55.0), (0.0, 1, False)).u == 0      # T_max: off despite u = 1
    assert f.step(2.0, (2.0, 54.9), (0.0, 1, False)).u == 0      # same command: stays off
    assert f.step(3.0, (3.0, 44.9), (0.0, 1, False)).u == 1      # T_min still heats
    assert f.step(4.0, (4.0, 54.0), (0.0, 1, False)).u == 1
    assert f.step(5.0, (5.0, 55.0), (0.0, 1, False)).u == 0
    assert f.step(900.0, (900.0, 54.0), (900.0, 1, False)).u == 1  # a new command rules again


def test_stale_command_falls_back_to_local_hysteresis():
    f = Failsafe(BAND, PARAMS)
    f.step(0.0, (0.0, 50.0), (0.0, 1, False))
    out = f.step(61.0, (61.0, 50.0), (0.0, 0, False))                     # command 61 s old > 60 s
    assert (out.u, out.mode) == (1, Mode.LOCAL_HYSTERESIS) and "61 s old" in out.reason
    assert f.step(62.0, (62.0, 55.0), None).u == 0                 # heats up to T_max ...
    assert f.step(63.0, (63.0, 50.0), None).u == 0                 # ... rests in the band ...
    assert f.step(64.0, (64.0, 45.0), None).u == 1                 # ... heats again at T_min
    assert "no agent command yet" in Failsafe(BAND, PARAMS).step(0.0, (0.0, 50.0), None).reason


def test_an_agents_own_safe_action_yields_to_fresh_readings_here():
    f = Failsafe(BAND, PARAMS)
    f.step(0.0, (0.0, 50.0), (0.0, 1, False))
    out = f.step(1.0, (1.0, 50.0), (1.0, 0, True))     # the agent lost its readings: "off"
    assert (out.u, out.mode) == (1, Mode.LOCAL_HYSTERESIS) and "safe action" in out.reason


@pytest.mark.parametrize("reading", [None, (0.0, math.nan), (0.0, -5.0), (0.0, 120.0), (0.0, 50.0),
                                     (0.0, 40.0)])
def test_untrusted_temperature_hands_control_to_the_appliance_thermostat(reading):
    f = Failsafe(BAND, PARAMS)
    now = 20.0 if reading and math.isfinite(reading[1]) and 0 < reading[1] < 100 else 0.0  # stale
    out = f.step(now, reading, (now, 0, False))
    assert (out.u, out.mode) == (1, Mode.APPLIANCE_THERMOSTAT)
    assert "appliance thermostat" in out.reason


def test_stale_reading_last_seen_hot_stays_off_for_hot_hold_s_only():
    f = Failsafe(BAND, PARAMS)
    f.step(0.0, (0.0, 56.0), (0.0, 1, False))
    out = f.step(50.0, (0.0, 56.0), (50.0, 1, False))
    assert (out.u, out.mode) == (0, Mode.HOT_HOLD)
    out = f.step(101.0, (0.0, 56.0), (100.0, 1, False))
    assert (out.u, out.mode) == (1, Mode.APPLIANCE_THERMOSTAT)


def test_weekly_anti_legionella_cycle_heats_to_60_then_ends():
    params = FailsafeParams(legionella=True, legionella_weekday=6, legionella_hour=14)
    sunday_14 = datetime(2026, 3, 29, 14, 0, tzinfo=BRUSSELS).timestamp()  # DST day in Brussels
    assert legionella_window_start(sunday_14 + 60, params) == sunday_14
    assert legionella_window_start(sunday_14 - 60, params) == sunday_14 - 7 * 86400 + 3600  # CET a week before
    f = Failsafe(BAND, params)
    assert f.step(sunday_14 - 60, (sunday_14 - 60, 56.0), (sunday_14 - 60, 0, False)).mode == Mode.AGENT
    out = f.step(sunday_14 + 60, (sunday_14 + 60, 56.0), (sunday_14, 0, False))
    assert (out.u, out.mode) == (1, Mode.LEGIONELLA)                # lifts T_max and the agent
    out = f.step(sunday_14 + 3600, (sunday_14 + 3600, 60.2), (sunday_14 + 3600, 1, False))
    assert (out.u, out.mode) == (0, Mode.AGENT)                     # reached: Eq. 10 again
    assert f.step(sunday_14 + 3700, (sunday_14 + 3700, 57.0), (sunday_14 + 3700, 1, False)).mode == Mode.AGENT


def test_anti_legionella_skips_a_week_that_was_hot_and_gives_up_after_max_h():
    params = FailsafeParams(legionella=True, legionella_weekday=6, legionella_hour=14, legionella_max_h=2.0)
    sunday_14 = datetime(2026, 6, 7, 14, 0, tzinfo=BRUSSELS).timestamp()
    f = Failsafe(BAND, params)
    f.step(sunday_14 - 86400, (sunday_14 - 86400, 61.0), (sunday_14 - 86400, 0, False))   # hot yesterday
    assert f.step(sunday_14 + 60, (sunday_14 + 60, 50.0), (sunday_14, 0, False)).mode == Mode.AGENT
    g = Failsafe(BAND, params)
    assert g.step(sunday_14 + 60, (sunday_14 + 60, 50.0), (sunday_14, 0, False)).mode == Mode.LEGIONELLA
    assert g.step(sunday_14 + 7201, (sunday_14 + 7201, 58.0), (sunday_14 + 7200, 0, False)).mode == Mode.AGENT


def test_relay_link_sends_changes_repeats_and_resends_on_a_mismatch():
    link = RelayLink(republish_s=60.0, reading_timeout_s=10.0, mismatch_s=1.0)
    on, off = Output(1, Mode.AGENT, ""), Output(0, Mode.AGENT, "")
    assert link.due(on, 0.0, 1000.0, None)                        # nothing sent yet
    assert link.mark_sent(1, 0.0) and not link.mark_sent(1, 0.5)  # a change, then a repeat
    assert not link.due(on, 30.0, 1030.0, (1029.5, 1.0))          # the device agrees
    assert link.due(off, 30.0, 1030.0, (1029.5, 1.0))             # a change goes at once
    assert link.due(on, 60.5, 1060.5, None)                       # republish_s after the last send
    link.mark_sent(1, 40.0)
    assert not link.due(on, 40.5, 1040.5, (1040.4, 0.0))          # mismatch, but just sent
    assert link.due(on, 41.0, 1041.0, (1040.9, 0.0))              # mismatch 1 s after sending
    assert not link.due(on, 41.0, 1041.0, (1039.0, 0.0))          # an old report says nothing
    assert not link.due(on, 41.0, 1041.0, (1040.9, math.nan))     # nor an unreadable one


def test_relay_link_after_a_reconnect_resends_but_holds_a_stale_reading_fallback_back():
    link = RelayLink(republish_s=60.0, reading_timeout_s=10.0)
    link.mark_sent(0, 0.0)
    link.reconnected(100.0)
    assert link.due(Output(0, Mode.AGENT, ""), 100.0, 0.0, None)  # same state, sent again at once
    for mode in (Mode.APPLIANCE_THERMOSTAT, Mode.HOT_HOLD):
        assert not link.due(Output(1, mode, ""), 109.0, 0.0, None)   # readings may come yet
        assert link.due(Output(1, mode, ""), 110.0, 0.0, None)
    assert link.due(Output(1, Mode.LOCAL_HYSTERESIS, ""), 101.0, 0.0, None)


def test_relay_link_never_holds_back_what_the_user_ordered_after_a_reconnect():
    """The pause switch's relay on is APPLIANCE_THERMOSTAT too, but it is no stale-reading
    fallback: it goes at once, however young the connection."""
    link = RelayLink(republish_s=60.0, reading_timeout_s=120.0)
    link.reconnected(100.0)
    paused = Output(1, Mode.APPLIANCE_THERMOSTAT, "paused")
    assert not link.due(paused, 100.5, 0.0, None)
    assert link.due(paused, 100.5, 0.0, None, ordered=True)


@pytest.mark.parametrize("field, value", [("command_timeout_s", 0.0), ("reading_timeout_s", math.nan),
                                          ("legionella_c", 90.0), ("legionella_weekday", 7),
                                          ("legionella_hour", 24), ("timezone", "Mars/Olympus")])
def test_bad_failsafe_parameters_are_named(field, value):
    with pytest.raises(ValueError, match=field):
        FailsafeParams(**{field: value})


# --- bridge YAML ---

def minimal(**sections):
    data = {"broker": {"host": "127.0.0.1"},
            "relay": {"command_topic": "ewh/relay/set", "payload_on": "ON", "payload_off": "OFF"},
            "temperatures": {"t_backup": {"topic": "ewh/t", "unit": "C"}}}
    for key, value in sections.items():
        section, _, sub = key.partition("__")
        if sub:
            data[section][sub] = value
        else:
            data[section] = value
    return data


def test_shipped_configs_parse(tmp_path):
    secret = tmp_path / "pw"
    secret.write_text("s3cret\n")
    ca = tmp_path / "ca.pem"
    ca.write_text("not read by the parser\n")
    for name in ("shelly_plus_1pm.yaml", "home_assistant.yaml"):
        data = yaml.safe_load((ROOT / "ewh_control" / "hardware" / "config" / name).read_text())
        data["broker"]["password_file"] = str(secret)
        if "tls" in data["broker"]:
            data["broker"]["tls"]["ca_certs"] = str(ca)
        config = parse_config(data, name)
        assert config.broker.password == "s3cret" and config.t_backup.unit == "C"
    shelly = parse_config({**yaml.safe_load((ROOT / "ewh_control/hardware/config/shelly_plus_1pm.yaml").read_text()),
                           "broker": {"host": "x"}})
    status = b'{"id":0,"source":"MQTT","output":true,"apower":2391.4,"voltage":231.2}'
    assert shelly.relay.state.switch_state(status) == 1.0 and shelly.power.value(status) == 2391.4
    assert shelly.t_backup.value(b'{"id":100,"tC":51.3,"tF":124.3}') == 51.3
    assert shelly.poll.payload == "status_update"


def test_payload_formats_and_units():
    config = parse_config(minimal(power={"topic": "ewh/p", "unit": "kW"},
                                  relay__state={"topic": "ewh/relay"},
                                  temperatures={"t_backup": {"topic": "t", "field": "sensors.1.v", "unit": "F"}}))
    assert config.power.value(b"2.4") == 2400.0
    assert math.isnan(config.power.value(b"unavailable"))
    assert [config.relay.state.switch_state(p) for p in (b"ON", b"off", b"1")] == [1.0, 0.0, 1.0]
    assert math.isnan(config.relay.state.switch_state(b"?"))
    assert config.t_backup.value(b'{"sensors":[{"v":0},{"v":122.0}]}') == pytest.approx(50.0)
    assert math.isnan(config.t_backup.value(b'{"sensors":[]}'))
    assert math.isnan(config.t_backup.value(b"\xff\xfe"))


@pytest.mark.parametrize("data, named", [
    (minimal(broker={}), "broker.host: required"),
    (minimal(broker__port=70000), "broker.port"),
    (minimal(broker__password="x"), "broker.username: required"),
    (minimal(broker__tls={"ca_certs": "/nonexistent/ca.pem"}), "broker.tls.ca_certs: no such file"),
    (minimal(broker__reconnect_min_s=10, broker__reconnect_max_s=1), "broker.reconnect_min_s"),
    (minimal(relay__payload_off="ON"), "relay.payload_off"),
    (minimal(relay__qos=3), "relay.qos"),
    (minimal(relay__command_topic="ewh/+/set"), "relay.command_topic: wildcards"),
    (minimal(relay__colour="red"), "relay: unknown key(s) ['colour']"),
    (minimal(temperatures={"t_backup": {"topic": "t", "unit": "K"}}), "temperatures.t_backup.unit"),
    (minimal(temperatures={"t_backup": {"topic": "t"}}), "temperatures.t_backup.unit: required"),
    (minimal(temperatures={"t_top": {"topic": "t", "unit": "C"}}), "temperatures.t_backup: required"),
    (minimal(power={"topic": "p", "unit": "W", "field": "a..b"}), "power.field"),
    (minimal(power={"topic": 5, "unit": "W"}), "power.topic: must be str"),
    (["not", "a", "mapping"], "must be a mapping"),
])
def test_config_errors_name_the_file_and_key(data, named):
    with pytest.raises(BridgeConfigError, match=r"^heater\.yaml: ") as err:
        parse_config(data, "heater.yaml")
    assert named in str(err.value)


def test_config_file_errors(tmp_path):
    with pytest.raises(BridgeConfigError, match="cannot read"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("broker: [\n")
    with pytest.raises(BridgeConfigError, match="bad.yaml: not valid YAML"):
        load_config(bad)


# --- state file ---

def test_state_round_trip_and_atomic_replace(tmp_path):
    path = tmp_path / "agent.state"
    state_store.save(path, {"u_prev": np.int8(1), "w": np.arange(6.0).reshape(2, 3)}, {"controller": "hc"})
    state_store.save(path, {"u_prev": np.int8(0), "w": np.ones(3)}, {"controller": "hc", "step": 2})
    arrays, meta = state_store.load(path)
    assert int(arrays["u_prev"]) == 0 and arrays["w"].tolist() == [1.0, 1.0, 1.0]
    assert meta == {"controller": "hc", "step": 2}
    assert [p.name for p in tmp_path.iterdir()] == ["agent.state"]   # no temporary files left


def _holder(path: Path) -> subprocess.Popen:
    """Another process holding the lock of state file `path` until its stdin closes."""
    code = ("import sys; from ewh_control.agent import state_store; state_store.lock(sys.argv[1]); "
            "print('locked', flush=True); sys.stdin.read()")
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)], cwd=ROOT, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline() == "locked\n"  # blocks until it holds the lock
    return proc


def test_a_state_file_is_used_by_one_process_at_a_time(tmp_path):
    path = tmp_path / "agent.state"
    holder = _holder(path)
    try:
        (tmp_path / "link.state").symlink_to(path)
        for name in (path, tmp_path / "link.state", tmp_path / ".." / tmp_path.name / "agent.state"):
            with pytest.raises(state_store.StateFileError) as err:
                state_store.lock(name)
            assert str(err.value).startswith(f"{path}: in use by another agent (process {holder.pid}, "
                                             f"lock {path}.lock)"), err.value
    finally:
        holder.stdin.close()
        holder.wait(timeout=60)
    mine = state_store.lock(path)  # free once its holder has exited
    with pytest.raises(state_store.StateFileError, match=f"process {os.getpid()}"):
        state_store.lock(path)  # a second user in this process too
    mine.release()
    state_store.lock(path).release()


def test_damaged_state_files_are_refused_by_name(tmp_path):
    path = tmp_path / "agent.state"
    state_store.save(path, {"u_prev": np.int8(1)})
    data = path.read_bytes()
    path.write_bytes(data[:-10])
    with pytest.raises(state_store.StateFileError, match="agent.state: checksum mismatch"):
        state_store.load(path)
    path.write_bytes(data[:-1] + bytes([data[-1] ^ 1]))
    with pytest.raises(state_store.StateFileError, match="checksum"):
        state_store.load(path)
    path.write_bytes(b"PK\x03\x04 a zip, not ours")
    with pytest.raises(state_store.StateFileError, match="bad magic"):
        state_store.load(path)
    with pytest.raises(ValueError, match="reserved"):
        state_store.save(path, {"__meta__": np.zeros(1)})


# --- wall-clock periods ---

def test_periods_follow_local_time():
    tz = check_period(900.0, "Europe/Brussels")
    t = datetime(2026, 10, 25, 2, 20, tzinfo=tz).timestamp()        # the repeated hour of DST end
    assert datetime.fromtimestamp(period_start(t, 900.0, tz), tz).minute == 15
    assert period_start(t + 0.5, 2.0, tz) == period_start(t, 2.0, tz)
    with pytest.raises(ValueError, match="period_s"):
        check_period(7.0, "Europe/Brussels")
    with pytest.raises(ValueError, match="timezone"):
        check_period(900.0, "Nowhere/City")


def test_held_signal_mean_is_time_weighted_and_ignores_stale_stretches():
    s = HeldSignal(hold_s=10.0, keep_s=100.0)
    s.add(0.0, 100.0)
    s.add(5.0, 300.0)    # held until 15 (hold), then nothing until 20
    s.add(20.0, 0.0)
    mean, coverage = s.mean(0.0, 30.0)
    assert mean == pytest.approx((100 * 5 + 300 * 10 + 0 * 10) / 25) and coverage == pytest.approx(25 / 30)


def test_hardware_topic_names_are_spelled_only_in_msg_schemas():
    import ast

    from msg_schemas import hardware
    names = {r.topic for r in hardware.RECORDS}
    offenders = [f"{path.relative_to(ROOT)}:{node.lineno}"
                 for package in ("ewh_control", "ewh_sim", "tariff_monitor")
                 for path in (ROOT / package).rglob("*.py")
                 for node in ast.walk(ast.parse(path.read_text()))
                 if isinstance(node, ast.Constant) and node.value in names]
    assert not offenders, offenders
