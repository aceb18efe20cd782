"""A real heater's chain on wall-clock time, through a real mosquitto on 127.0.0.1.

The heater is the plant simulator behind a Shelly Plus 1PM's MQTT interface (the shipped
config), stepping on wall time 450x faster than real (a 2 s control period is one paper step),
but never faster than the bridge takes its readings: on a busy machine the tank's clock slows
down with its fail-safe, as a real tank's second is nothing to a bridge stalled for one.
Chain: heater -> mosquitto -> bridge -> agent -> bridge -> mosquitto -> relay. The test kills the
agent (SIGKILL) and restarts it, then stops and restarts the broker, and checks that the backup
temperature never leaves the comfort band and that control returns each time.
"""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import paho.mqtt.client as mqtt
import pytest
import yaml

from ewh_control.hardware.failsafe import Mode

ROOT = Path(__file__).resolve().parents[1]
SHELLY = ROOT / "ewh_control/hardware/config/shelly_plus_1pm.yaml"
PREFIX = "shellyplus1pm-ewh"   # its topic prefix
T_MIN, T_MAX, TOLERANCE = 45.0, 55.0, 0.6   # one heater step + one bridge tick of overshoot


def test_bridge_keeps_the_band_when_the_agent_dies_and_the_broker_drops(
        ros_domain, dds_shm_cleanup, tmp_path, mqtt_broker, bridge_yaml, mqtt_heater, processes):
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node

    from msg_schemas.contract import EWH_COMMAND, EWH_STATE
    from msg_schemas.hardware import FALLBACK, live
    from msg_schemas.rosnode import record_subscription

    broker = mqtt_broker()
    config = bridge_yaml(broker, yaml.safe_load(SHELLY.read_text()))
    bridge_log, agent_log = tmp_path / "bridge.log", tmp_path / "agent.log"
    agent_params = ("clock_mode:=wall", "period_s:=2.0", "stale_s:=1.0",
                    f"state_file:={tmp_path / 'agent.state'}")
    heater = mqtt_heater(broker, paced=True)
    procs = {"bridge": processes.node("ewh_control.hardware.mqtt_bridge", bridge_log, f"config:={config}",
                                      "tick_s:=0.05", "command_timeout_s:=5.0", "reading_timeout_s:=1.0"),
             "agent": processes.node("ewh_control.agent.node", agent_log, *agent_params)}
    rclpy.init()
    probe = Node("probe")
    events, commands = [], []   # (monotonic s, record)
    probe.subs = [record_subscription(probe, FALLBACK, lambda v: events.append((time.monotonic(), v))),
                  record_subscription(probe, live(EWH_COMMAND), lambda v: commands.append((time.monotonic(), v))),
                  record_subscription(probe, live(EWH_STATE), heater.on_bridge_state)]
    executor = EventsExecutor()
    executor.add_node(probe)

    def wait_for(what, predicate, timeout_s):
        deadline = time.monotonic() + timeout_s
        while not predicate():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            executor.spin_once(timeout_sec=0.02)

    def mode_since(t0):
        return [Mode(int(e["mode"])) for t, e in events if t >= t0]

    try:
        t0 = time.monotonic()
        wait_for("the agent's commands to rule", lambda: Mode.AGENT in mode_since(t0) and commands, 90)
        wait_for("a few control periods", lambda: len(commands) >= 3, 60)

        procs["agent"].send_signal(signal.SIGKILL)
        procs["agent"].wait(timeout=10)
        t_kill = time.monotonic()
        wait_for("local hysteresis", lambda: Mode.LOCAL_HYSTERESIS in mode_since(t_kill), 60)
        t_local = time.monotonic()
        local = next(e for t, e in events if t >= t_kill and Mode(int(e["mode"])) == Mode.LOCAL_HYSTERESIS)
        assert local["command_age_s"] >= 5.0     # not before the command is older than its limit
        wait_for("the bridge to switch the relay on its own", lambda: heater.switches_since(t_local) >= 1, 30)

        procs["agent"] = processes.node("ewh_control.agent.node", agent_log, *agent_params)
        t_restart = time.monotonic()
        wait_for("the restarted agent to rule again", lambda: Mode.AGENT in mode_since(t_restart), 60)

        # cut the broker just after the relay went off, so the tank has heat for the outage: no
        # command can reach the relay while the broker is down (see docs/connect-your-heater.md)
        wait_for("the relay off near T_max", lambda: heater.log[-1][2] == 0 and heater.log[-1][1] >= 53.5, 35)
        broker.stop()
        t_cut = time.monotonic()
        wait_for("the stale-reading fallback", lambda: any(
            m in (Mode.HOT_HOLD, Mode.APPLIANCE_THERMOSTAT) for m in mode_since(t_cut)), 30)
        wait_for("the agent to see the outage (stale readings)", lambda: any(
            t > t_cut and c["fallback"] == 1.0 for t, c in commands), 30)
        commands_before = heater.commands
        broker.start()
        t_back = time.monotonic()
        wait_for("control after the outage", lambda: Mode.AGENT in mode_since(t_back), 60)
        wait_for("a command to reach the relay again", lambda: heater.commands > commands_before, 60)
        wait_for("the agent to see fresh readings again", lambda: sum(
            1 for t, c in commands if t > t_back and c["fallback"] == 0.0) >= 2, 60)
        wait_for("the loop to go on switching", lambda: heater.switches_since(t_back + 1.0) >= 1, 35)
        t_end = time.monotonic()
    finally:
        processes.stop(*procs.values())
        probe.destroy_node()
        rclpy.try_shutdown()
        heater.close()
        broker.stop()

    (tmp_path / "trace.json").write_text(json.dumps({"heater": heater.log, "t0": t0, "t_end": t_end,
                                                     "events": events, "commands": commands}))
    temps = [t_b for t, t_b, _ in heater.log if t0 < t < t_end]
    print(f"T_b within [{min(temps):.2f}, {max(temps):.2f}] C over {len(temps)} tank steps "
          f"({len(temps) * heater.params.step_s / 3600:.1f} simulated hours) in {t_end - t0:.0f} s")
    assert T_MIN - TOLERANCE <= min(temps) and max(temps) <= T_MAX + TOLERANCE, (min(temps), max(temps))
    # counted in the tank's own 30 s steps (its clock slows when the machine stalls, wall time does not)
    switches = [i for i in range(1, len(heater.log)) if heater.log[i][2] != heater.log[i - 1][2]
                and t0 < heater.log[i][0] < t_end]
    assert min(np.diff(switches)) >= 5, "the relay chatters"   # 150 simulated seconds or more apart
    bridge_text, agent_text = bridge_log.read_text(), agent_log.read_text()
    assert "fail-safe mode LOCAL_HYSTERESIS: agent command" in bridge_text
    assert "lost MQTT broker" in bridge_text and "Traceback" not in bridge_text
    assert "restored u_prev=" in agent_text and "Traceback" not in agent_text


def test_the_virtual_heater_closes_the_loop_with_the_bridge_and_the_agent(
        ros_domain, dds_shm_cleanup, tmp_path, mqtt_broker, bridge_yaml, processes):
    """Virtual heater, bridge and agent as a user starts them, on mosquitto, with one YAML. The
    agent's band stops at 50.5 C, the bridge's at 55 C: a relay that goes off near 50.5 C and on
    again, the tank kept below 55 C, is the agent deciding on the virtual heater's readings."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node

    from msg_schemas.contract import EWH_COMMAND
    from msg_schemas.hardware import HEATER, live
    from msg_schemas.rosnode import record_subscription

    broker = mqtt_broker()
    data = yaml.safe_load((ROOT / "ewh_control/hardware/config/virtual_heater.yaml").read_text())
    data["poll"]["interval_s"] = 0.5
    config = bridge_yaml(broker, data)
    statuses = []   # (monotonic s, topic, JSON), what the virtual heater publishes
    watcher = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="test-watcher")
    watcher.username_pw_set(broker.user, broker.password)
    watcher.on_connect = lambda c, u, f, rc, p: c.subscribe(f"{PREFIX}/status/#", qos=1)
    watcher.on_message = lambda c, u, m: statuses.append((time.monotonic(), m.topic, json.loads(m.payload)))
    watcher.connect("127.0.0.1", broker.port)
    watcher.loop_start()
    heater_log = tmp_path / "virtual_heater.log"
    heater = processes.run([sys.executable, "-m", "ewh_control.hardware.virtual_heater", "--config", str(config),
                            "--speedup", "240", "--draw-l-per-h", "20", "--t-init-c", "50.2"],
                           heater_log, stdout=open(heater_log, "ab"))
    processes.node("ewh_control.hardware.mqtt_bridge", tmp_path / "bridge.log", f"config:={config}",
                   "tick_s:=0.05", "command_timeout_s:=5.0", "reading_timeout_s:=3.0")
    processes.node("ewh_control.agent.node", tmp_path / "agent.log", "clock_mode:=wall", "period_s:=1.0",
                   "stale_s:=2.0", "controller:=rbc", "t_rbc_h:=0.0", "duration_h:=24.0", "t_max_c:=50.5")
    rclpy.init()
    probe = Node("probe")
    commands, modes = [], []
    probe.subs = [record_subscription(probe, live(EWH_COMMAND), commands.append),
                  record_subscription(probe, HEATER, lambda v: modes.append(Mode(int(v["mode"]))))]
    executor = EventsExecutor()
    executor.add_node(probe)

    def relay_states(t0):
        """The relay states the virtual heater reported since t0, each change once."""
        states = [s["output"] for t, topic, s in statuses if t >= t0 and topic.endswith("switch:0")]
        return [state for state, before in zip(states, [None] + states) if state != before]

    def cycled(states):   # on, off at the agent's T_max, on again
        return True in states and states[states.index(True):][:3] == [True, False, True]

    try:
        deadline = time.monotonic() + 120   # a guard against a hang only
        while not any(c["fallback"] == 0.0 for c in commands):
            assert time.monotonic() < deadline and heater.poll() is None, heater_log.read_text()
            executor.spin_once(timeout_sec=0.05)
        t0 = time.monotonic()
        while not cycled(relay_states(t0)):
            assert time.monotonic() < deadline, (relay_states(t0), heater_log.read_text())
            executor.spin_once(timeout_sec=0.05)
        heater.send_signal(signal.SIGINT)
        assert heater.wait(timeout=15) == 0
    finally:
        probe.destroy_node()
        rclpy.try_shutdown()
        watcher.disconnect()
        watcher.loop_stop()
    temps = [s["tC"] for t, topic, s in statuses if t >= t0 and topic.endswith("temperature:100")]
    print(f"relay {relay_states(t0)}, T_b within [{min(temps)}, {max(temps)}] C")
    assert max(temps) < 54.0   # the agent's band rules, not the bridge's 55 C (margin: a stalled agent overshoots)
    assert any(c["u"] == 0.0 and c["u_policy"] == 1.0 and c["fallback"] == 0.0 for c in commands)  # its Eq. 10
    assert Mode.AGENT in modes
    text = heater_log.read_text()
    assert "relay off" in text and "relay on" in text and "stopped" in text and "Traceback" not in text


def test_wall_clock_agent_decides_on_period_boundaries_and_is_safe_on_stale_readings(ros_domain, tmp_path):
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from ewh_control.agent import state_store
    from ewh_control.agent.node import AgentNode
    from msg_schemas.contract import EWH_COMMAND, EWH_STATE
    from msg_schemas.convert import to_msg
    from msg_schemas.hardware import HEATER, live
    from msg_schemas.rosnode import record_publisher, record_subscription

    state_file = tmp_path / "agent.state"
    rclpy.init()
    try:
        agent = AgentNode(parameter_overrides=[
            Parameter("clock_mode", value="wall"), Parameter("period_s", value=0.5),
            Parameter("stale_s", value=0.4), Parameter("state_file", value=str(state_file))])
        probe = Node("probe")
        commands = []
        probe.sub = record_subscription(probe, live(EWH_COMMAND), commands.append)
        state_pub, heater_pub = record_publisher(probe, live(EWH_STATE)), record_publisher(probe, HEATER)
        executor = EventsExecutor()
        executor.add_node(agent)
        executor.add_node(probe)

        def run_until(what, predicate, t_backup=None, heater_u=None, guard_s=60.0):
            """Spin, publishing readings every 50 ms, until `predicate()`; the limit only guards
            against a hang."""
            deadline, next_publish = time.monotonic() + guard_s, 0.0
            while not predicate():
                assert time.monotonic() < deadline, f"timed out waiting for {what}"
                executor.spin_once(timeout_sec=0.01)
                if time.monotonic() < next_publish:
                    continue
                next_publish = time.monotonic() + 0.05
                now = time.time()
                if t_backup is not None:
                    state_pub.publish(to_msg(live(EWH_STATE), {"stamp_s": now, "t_top_c": t_backup,
                        "t_bottom_c": t_backup, "t_backup_c": t_backup, "t_mean_c": t_backup}))
                if heater_u is not None:
                    heater_pub.publish(to_msg(HEATER, {"stamp_s": now, "relay_on": heater_u,
                                                       "p_ewh_w": 2400.0 * heater_u, "u": heater_u, "mode": 0.0}))

        def decided_after(t_s):
            """Commands of period boundaries a whole period after t_s: any reading from before t_s
            is stale (stale_s 0.4 s < period 0.5 s) when they are decided."""
            return [c for c in commands if c["stamp_s"] >= t_s + 0.5]

        run_until("two commands on fresh readings", lambda: sum(c["fallback"] == 0.0 for c in commands) >= 2,
                  t_backup=44.0)                          # below T_min: Eq. 10 heats
        heated = [c for c in commands if c["fallback"] == 0.0]
        assert all(c["u"] == 1.0 for c in heated)
        stamps = [c["stamp_s"] for c in commands]
        assert all(stamp % 0.5 == 0.0 for stamp in stamps)             # local period boundaries
        periods = np.diff(stamps) / 0.5   # one decision per boundary, in order; a boundary a stalled
        assert (periods >= 1).all() and (periods == np.round(periods)).all()   # machine missed is skipped
        assert int(state_store.load(state_file)[0]["u_prev"]) == 1
        t_off = time.time()
        run_until("two commands after the relay went off", lambda: len(decided_after(t_off)) >= 2,
                  t_backup=50.0, heater_u=0.0)            # the bridge switched off within the band
        assert all(c["u"] == 0.0 for c in decided_after(t_off))
        t_stop = time.time()
        run_until("a command after the readings stopped", lambda: decided_after(t_stop))
        assert all(c["fallback"] == 1.0 and c["u"] == 0.0 for c in decided_after(t_stop))  # stale: safe
    finally:
        agent.destroy_node()
        probe.destroy_node()
        rclpy.try_shutdown()


@pytest.mark.parametrize("params, named", [
    (["clock_mode:=lockstep"], "clock_mode"),
    (["clock_mode:=wall", "period_s:=7.0"], "period_s"),
    (["clock_mode:=wall", "state_file:={bad}"], "state_file: {bad}: checksum mismatch"),
])
def test_agent_refuses_bad_wall_clock_parameters(ros_domain, tmp_path, params, named):
    bad = tmp_path / "agent.state"
    bad.write_bytes(b"EWHSTATE1\n" + b"0" * 64 + b"\nPK broken")
    params = [p.format(bad=bad) for p in params]
    cmd = [sys.executable, "-m", "ewh_control.agent.node", "--ros-args"] + [a for p in params for a in ("-p", p)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 2 and named.format(bad=bad) in out.stderr and "Traceback" not in out.stderr


@pytest.mark.parametrize("clock_mode", ["wall", "sim"])
def test_a_second_agent_on_the_same_state_file_is_refused(ros_domain, tmp_path, clock_mode):
    """The first agent holds the state file's lock; the second, given it by another name, exits 2
    naming the file and the first; once the first has exited, an agent gets the file again."""
    path = tmp_path / "agent.state"
    (tmp_path / "alias.state").symlink_to(path)
    lock = tmp_path / "agent.state.lock"

    def agent(name):
        return [sys.executable, "-m", "ewh_control.agent.node", "--ros-args", "-p", f"clock_mode:={clock_mode}",
                "-p", f"state_file:={name}"]

    def start_holding(name):
        proc = subprocess.Popen(agent(name), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                text=True)
        deadline = time.monotonic() + 60  # only a guard against a hang: we wait for the lock's pid
        while not (lock.exists() and lock.read_text().strip() == str(proc.pid)):
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.05)
        return proc

    first = start_holding(path)
    try:
        second = subprocess.run(agent(tmp_path / "alias.state"), capture_output=True, text=True, timeout=60,
                                cwd=ROOT)
        assert second.returncode == 2 and "Traceback" not in second.stderr, second.stderr
        assert (f"parameter state_file: {path}: in use by another agent (process {first.pid}, "
                f"lock {lock})") in second.stderr
    finally:  # however it ends (SIGINT may come before it spins), the kernel drops its lock
        first.send_signal(signal.SIGINT)
        first.communicate(timeout=60)
    third = start_holding(path)
    third.send_signal(signal.SIGINT)
    third.communicate(timeout=60)


@pytest.mark.parametrize("module, params, named", [
    ("ewh_control.hardware.mqtt_bridge", [], "parameter config"),
    ("ewh_control.hardware.mqtt_bridge", ["config:=/nonexistent.yaml"], "/nonexistent.yaml: cannot read"),
    ("ewh_control.hardware.mqtt_bridge", ["config:=ewh_control/hardware/config/home_assistant.yaml"],
     "broker.password_file"),
    ("ewh_control.hardware.p1_reader", ["source:=dongle:23"], "parameter source"),
    ("tariff_monitor.monitor_node", ["clock_mode:=wall", "step_s:=7.0"], "period_s"),
])
def test_hardware_nodes_name_the_bad_parameter(ros_domain, module, params, named):
    cmd = [sys.executable, "-m", module, "--ros-args"] + [a for p in params for a in ("-p", p)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 2 and named in out.stderr and "Traceback" not in out.stderr


def test_the_virtual_heater_says_in_one_line_what_stops_it(tmp_path):
    with socket.socket() as s:   # bound, not listening: nothing answers on that port
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        cmd = [sys.executable, "-m", "ewh_control.hardware.virtual_heater"]
        out = subprocess.run(cmd + ["--port", str(port)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert out.stderr.strip() == (f"error: cannot reach the MQTT broker at 127.0.0.1:{port}: Connection refused "
                                  "(start mosquitto, or give --host/--port)")
    bad = tmp_path / "heater.yaml"
    bad.write_text("broker: {host: 127.0.0.1}\nrelay: {command_topic: x}\n")
    for args, named in ((["--config", str(bad)], "relay.payload_on: required"),
                        (["--speedup", "0"], "argument --speedup: must be within (0, 3600]")):
        out = subprocess.run(cmd + args, capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert out.returncode == 2 and named in out.stderr and "Traceback" not in out.stderr, out.stderr
    assert "--speedup" in subprocess.run(cmd + ["--help"], capture_output=True, text=True, timeout=60,
                                         cwd=ROOT).stdout


def test_the_mqtt_link_refuses_paho_mqtt_1_in_one_line(tmp_path):
    """paho-mqtt 1.x (Debian 12's python3-paho-mqtt is 1.6) lacks the 2.x callback API: a stand-in
    for the old package, found first on PYTHONPATH, has just its version and client module."""
    (tmp_path / "paho/mqtt").mkdir(parents=True)
    (tmp_path / "paho/__init__.py").write_text("")
    (tmp_path / "paho/mqtt/__init__.py").write_text('__version__ = "1.6.1"\n')
    (tmp_path / "paho/mqtt/client.py").write_text("class Client:\n    pass\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(ROOT)])}
    virtual = ROOT / "ewh_control/hardware/config/virtual_heater.yaml"
    for module, args in (("ewh_control.hardware.mqtt_bridge", ["--ros-args", "-p", f"config:={virtual}"]),
                         ("ewh_control.hardware.virtual_heater", [])):
        out = subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=60,
                             cwd=ROOT, env=env)
        assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
        assert out.stderr.strip().startswith("error: paho-mqtt 1.6.1 is installed, but the MQTT link needs "
                                             "paho-mqtt >= 2.0"), out.stderr


def make_certificates(tmp_path: Path) -> dict[str, Path]:
    """A throw-away CA and a server certificate for 127.0.0.1, made with the openssl CLI."""
    files = {name: tmp_path / f"{name}.pem" for name in ("ca", "ca_key", "server", "server_key", "csr")}
    ext = tmp_path / "san.ext"
    ext.write_text("subjectAltName=IP:127.0.0.1\n")
    for cmd in (
        ["req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj", "/CN=ewh-test-ca",
         "-keyout", files["ca_key"], "-out", files["ca"]],
        ["req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=127.0.0.1",
         "-keyout", files["server_key"], "-out", files["csr"]],
        ["x509", "-req", "-in", files["csr"], "-CA", files["ca"], "-CAkey", files["ca_key"],
         "-CAcreateserial", "-days", "1", "-extfile", ext, "-out", files["server"]],
    ):
        subprocess.run(["openssl", *map(str, cmd)], check=True, capture_output=True)
    return files


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI to make certificates")
def test_bridge_talks_tls_with_a_password_and_hands_an_unread_heater_to_its_thermostat(
        ros_domain, tmp_path, mqtt_broker, bridge_yaml, processes):
    """No reading ever arrives: after reading_timeout_s the bridge switches the relay on (the
    appliance thermostat rules), over TLS, authenticated."""
    certs = make_certificates(tmp_path)
    broker = mqtt_broker(tls={"cafile": certs["ca"], "certfile": certs["server"], "keyfile": certs["server_key"]})
    config = yaml.safe_load((ROOT / "ewh_control/hardware/config/home_assistant.yaml").read_text())
    path = bridge_yaml(broker, config, tls={"ca_certs": str(certs["ca"])})
    received = []
    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="test-relay")
    client.username_pw_set(broker.user, broker.password)
    client.tls_set(ca_certs=str(certs["ca"]))
    client.on_connect = lambda c, u, f, rc, p: c.subscribe(config["relay"]["command_topic"], qos=1)
    client.on_message = lambda c, u, msg: received.append((time.monotonic(), msg.payload.decode()))
    client.connect("127.0.0.1", broker.port)
    client.loop_start()
    log = tmp_path / "bridge.log"
    bridge = processes.node("ewh_control.hardware.mqtt_bridge", log, f"config:={path}", "tick_s:=0.05",
                            "reading_timeout_s:=1.0")
    try:
        deadline = time.monotonic() + 20
        while not received and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        processes.stop(bridge)
        client.disconnect()
        client.loop_stop()
        broker.stop()
    text = log.read_text()
    assert received and received[0][1] == "ON", text
    assert "connected to MQTT broker" in text
    assert "fail-safe mode APPLIANCE_THERMOSTAT: no temperature reading yet" in text
