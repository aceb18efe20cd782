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
import math
import os
import pwd
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import paho.mqtt.client as mqtt
import pytest
import yaml

from ewh_control.hardware.failsafe import Mode
from ewh_sim.plant import Plant
from ewh_sim.tank import TankParams

ROOT = Path(__file__).resolve().parents[1]
MOSQUITTO = "/usr/sbin/mosquitto"
PREFIX = "shellyplus1pm-ewh"   # the topic prefix of ewh_control/hardware/config/shelly_plus_1pm.yaml
USER, PASSWORD = "ewh", "heater-test-pw"
SPEEDUP = 450.0                # simulated seconds per wall second
T_MIN, T_MAX, TOLERANCE = 45.0, 55.0, 0.6   # one heater step + one bridge tick of overshoot
OUTAGE_STEPS = 30              # a broker outage lasts 15 simulated minutes (MqttHeater)

pytestmark = pytest.mark.skipif(not Path(MOSQUITTO).exists(), reason="mosquitto is not installed")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Broker:
    """mosquitto on 127.0.0.1 only, with a password file; stop() and start() cut and restore it."""

    def __init__(self, tmp_path: Path, tls: dict | None = None):
        self.port = free_port()
        passwords = tmp_path / "mosquitto.passwd"
        subprocess.run(["mosquitto_passwd", "-c", "-b", str(passwords), USER, PASSWORD], check=True,
                       capture_output=True)
        self.conf = tmp_path / "mosquitto.conf"
        # `user`: run as whoever runs the tests (as root mosquitto would switch to user
        # mosquitto, which cannot read pytest's private tmp_path)
        self.conf.write_text(f"listener {self.port} 127.0.0.1\nallow_anonymous false\n"
                             f"password_file {passwords}\npersistence false\n"
                             f"user {pwd.getpwuid(os.getuid()).pw_name}\n"
                             + "".join(f"{key} {value}\n" for key, value in (tls or {}).items()))
        self.log = open(tmp_path / "mosquitto.log", "ab")
        self.proc = None

    def start(self):
        self.proc = subprocess.Popen([MOSQUITTO, "-c", str(self.conf)], stdout=self.log, stderr=self.log)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=0.2).close()
                return
            except OSError:
                time.sleep(0.05)
        raise RuntimeError("mosquitto did not start")

    def stop(self):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=10)


class MqttHeater:
    """The plant on wall time behind a Shelly Gen2 relay and add-on probe: obeys
    <prefix>/command/switch:0, publishes <prefix>/status/switch:0 and temperature:100.

    `paced`: the tank's clock runs in its own simulated time, one step at most per reading the
    bridge has taken (`on_bridge_state`, the bridge's /ewh/state carrying the reading just
    published); until then the same status goes out again each step period. A real tank runs
    in real time, where a bridge stalled for a second by a busy machine misses nothing; at 450x a
    second would be 7.5 simulated minutes without a fail-safe. So the tank waits for its
    fail-safe (and, at the start, for the bridge to come up). Cut from the broker, nothing can
    read or switch it: it runs on unpaced for OUTAGE_STEPS (an outage of that simulated length,
    however long the machine takes to restore it), then stands still until it is back."""

    def __init__(self, port: int, draw_l_per_h: float = 40.0, t_init_c: float = 50.0, paced: bool = False):
        self.params = TankParams(step_s=30.0, substep_s=30.0)
        self.plant = Plant(self.params, t_init_c=t_init_c)
        self.draw_l = draw_l_per_h * self.params.step_s / 3600.0
        self.relay = 0
        self.commands = 0
        self.log: list[tuple[float, float, int]] = []   # (monotonic s, T_b, relay), one per step
        self.paced = paced
        self.published_c = math.nan   # the reading last published (as the bridge parses it)
        self.taken = threading.Event()
        self.outage_left = 0          # unpaced steps left while cut from the broker
        self.stop = threading.Event()
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="test-heater")
        self.client.username_pw_set(USER, PASSWORD)
        self.client.reconnect_delay_set(0.1, 0.5)
        self.client.on_connect = self.on_connect
        self.client.on_disconnect = self.on_disconnect
        self.client.on_message = self.on_message
        self.client.connect_async("127.0.0.1", port, keepalive=5)
        self.client.loop_start()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def on_connect(self, client, userdata, flags, reason, properties):
        self.outage_left = 0
        client.subscribe(f"{PREFIX}/command/switch:0", qos=1)

    def on_disconnect(self, client, userdata, flags, reason, properties):
        self.outage_left = OUTAGE_STEPS

    def on_message(self, client, userdata, msg):
        word = msg.payload.decode()
        if word in ("on", "off"):
            self.relay = int(word == "on")
            self.commands += 1

    def on_bridge_state(self, values: dict) -> None:
        """The bridge's /ewh/state record: it has taken the reading published last."""
        if values["t_backup_c"] == self.published_c:
            self.taken.set()

    def run(self):
        dt = self.params.step_s / SPEEDUP
        next_t = time.monotonic()
        power = 0.0
        t_b = self.plant.readings(0.0)["t_backup_c"]
        self.published_c = round(t_b, 2)
        while not self.stop.is_set():
            cut = self.outage_left > 0
            if not self.paced or self.taken.is_set() or cut:
                self.outage_left -= cut
                relay = self.relay
                power = self.plant.step(0.0, relay, self.draw_l)["p_ewh_w"]
                t_b = self.plant.readings(0.0)["t_backup_c"]
                self.log.append((time.monotonic(), t_b, relay))
                self.published_c = round(t_b, 2)
                self.taken.clear()   # after the new reading is set: a late record of the last one is no match
            self.client.publish(f"{PREFIX}/status/temperature:100",
                                json.dumps({"id": 100, "tC": self.published_c, "tF": round(t_b * 1.8 + 32, 2)}))
            self.client.publish(f"{PREFIX}/status/switch:0", json.dumps(
                {"id": 0, "source": "MQTT", "output": bool(self.relay), "apower": round(power, 1)}))
            # never catch up in a burst after a stall: the tank's clock just runs slower then
            next_t = max(next_t + dt, time.monotonic())
            self.stop.wait(max(0.0, next_t - time.monotonic()))

    def close(self):
        self.stop.set()
        self.thread.join(timeout=5)
        self.client.disconnect()
        self.client.loop_stop()

    def switches_since(self, t0: float) -> int:
        relays = [r for t, _, r in self.log if t >= t0]
        return sum(a != b for a, b in zip(relays, relays[1:]))


def node(module: str, log: Path, *params: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", module, "--ros-args"]
    for p in params:
        cmd += ["-p", p]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=open(log, "ab"))


def bridge_yaml(tmp_path: Path, broker: Broker, data: dict, **broker_keys) -> Path:
    """The bridge YAML of `data` on the test broker (its user, a password file, fast reconnects)."""
    (tmp_path / "pw").write_text(PASSWORD + "\n")
    data["broker"] = {"host": "127.0.0.1", "port": broker.port, "username": USER,
                      "password_file": str(tmp_path / "pw"), "keepalive_s": 5,
                      "reconnect_min_s": 0.2, "reconnect_max_s": 1.0, **broker_keys}
    path = tmp_path / "heater.yaml"
    path.write_text(yaml.safe_dump(data, allow_unicode=True))
    return path


def stop(*procs: subprocess.Popen) -> None:
    """SIGINT every process still running, then wait for each; one still there after 15 s is killed."""
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    for proc in procs:
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()


def test_bridge_keeps_the_band_when_the_agent_dies_and_the_broker_drops(ros_domain, dds_shm_cleanup,
                                                                        tmp_path):
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node

    from msg_schemas.contract import EWH_COMMAND, EWH_STATE
    from msg_schemas.hardware import FALLBACK, live
    from msg_schemas.rosnode import record_subscription

    broker = Broker(tmp_path)
    config = bridge_yaml(tmp_path, broker,
                         yaml.safe_load((ROOT / "ewh_control/hardware/config/shelly_plus_1pm.yaml").read_text()))
    bridge_log, agent_log = tmp_path / "bridge.log", tmp_path / "agent.log"
    agent_params = ("clock_mode:=wall", "period_s:=2.0", "stale_s:=1.0",
                    f"state_file:={tmp_path / 'agent.state'}")
    broker.start()
    heater = MqttHeater(broker.port, paced=True)
    procs = {"bridge": node("ewh_control.hardware.mqtt_bridge", bridge_log, f"config:={config}",
                            "tick_s:=0.05", "command_timeout_s:=5.0", "reading_timeout_s:=1.0"),
             "agent": node("ewh_control.agent_node", agent_log, *agent_params)}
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

        procs["agent"] = node("ewh_control.agent_node", agent_log, *agent_params)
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
        stop(*procs.values())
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
    assert heater.switches_since(t0) >= 4
    # counted in the tank's own 30 s steps (its clock slows when the machine stalls, wall time does not)
    switches = [i for i in range(1, len(heater.log)) if heater.log[i][2] != heater.log[i - 1][2]
                and t0 < heater.log[i][0] < t_end]
    assert min(np.diff(switches)) >= 5, "the relay chatters"   # 150 simulated seconds or more apart
    bridge_text, agent_text = bridge_log.read_text(), agent_log.read_text()
    assert "fail-safe mode LOCAL_HYSTERESIS: agent command" in bridge_text
    assert "lost MQTT broker" in bridge_text and "Traceback" not in bridge_text
    assert "restored u_prev=" in agent_text and "Traceback" not in agent_text


def test_wall_clock_agent_decides_on_period_boundaries_and_is_safe_on_stale_readings(ros_domain, tmp_path):
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from ewh_control.agent_node import AgentNode
    from ewh_control.hardware import state_store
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
        assert all(c["stamp_s"] % 0.5 == 0.0 for c in commands)       # local period boundaries
        assert np.diff([c["stamp_s"] for c in commands]).min() == 0.5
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
    cmd = [sys.executable, "-m", "ewh_control.agent_node", "--ros-args"] + [a for p in params for a in ("-p", p)]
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
        return [sys.executable, "-m", "ewh_control.agent_node", "--ros-args", "-p", f"clock_mode:={clock_mode}",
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
    ("ewh_control.hardware.mqtt_bridge", ["config:=ewh_control/hardware/config/home_assistant.yaml"], "broker.password_file"),
    ("ewh_control.hardware.p1_reader", ["source:=dongle:23"], "parameter source"),
    ("tariff_monitor.monitor_node", ["clock_mode:=wall", "step_s:=7.0"], "period_s"),
])
def test_hardware_nodes_name_the_bad_parameter(ros_domain, module, params, named):
    cmd = [sys.executable, "-m", module, "--ros-args"] + [a for p in params for a in ("-p", p)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 2 and named in out.stderr and "Traceback" not in out.stderr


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
def test_bridge_talks_tls_with_a_password_and_hands_an_unread_heater_to_its_thermostat(ros_domain, tmp_path):
    """No reading ever arrives: after reading_timeout_s the bridge switches the relay on (the
    appliance thermostat rules), over TLS, authenticated."""
    certs = make_certificates(tmp_path)
    broker = Broker(tmp_path, tls={"cafile": certs["ca"], "certfile": certs["server"],
                                   "keyfile": certs["server_key"]})
    config = yaml.safe_load((ROOT / "ewh_control/hardware/config/home_assistant.yaml").read_text())
    path = bridge_yaml(tmp_path, broker, config, tls={"ca_certs": str(certs["ca"])})
    received = []
    broker.start()
    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="test-relay")
    client.username_pw_set(USER, PASSWORD)
    client.tls_set(ca_certs=str(certs["ca"]))
    client.on_connect = lambda c, u, f, rc, p: c.subscribe(config["relay"]["command_topic"], qos=1)
    client.on_message = lambda c, u, msg: received.append((time.monotonic(), msg.payload.decode()))
    client.connect("127.0.0.1", broker.port)
    client.loop_start()
    log = tmp_path / "bridge.log"
    bridge = node("ewh_control.hardware.mqtt_bridge", log, f"config:={path}", "tick_s:=0.05", "reading_timeout_s:=1.0")
    try:
        deadline = time.monotonic() + 20
        while not received and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        stop(bridge)
        client.disconnect()
        client.loop_stop()
        broker.stop()
    text = log.read_text()
    assert received and received[0][1] == "ON", text
    assert "connected to MQTT broker" in text
    assert "fail-safe mode APPLIANCE_THERMOSTAT: no temperature reading yet" in text
