"""Test session setup: DDS stays on this machine, and each test run has its own ROS domain.

EWH_TEST_DOMAINS=LO-HI confines the suite's ROS domain ids to LO..HI (inclusive), so two suites
on one machine, each given its own range, never share a domain. Under pytest-xdist each worker
takes its own slice of the range.

Shared fixtures of the real-heater tests: a mosquitto broker (skipping only the tests that take
it when mosquitto is missing), the bridge's YAML on it, a Shelly-like simulated heater, and the
nodes started as processes; and the experiment's quick grid, run once per session.
"""

import itertools
import json
import math
import os
import pwd
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import paho.mqtt.client as mqtt
import pytest
import yaml

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


def domain_range(text: str | None) -> range:
    """The ROS domain ids the suite may use: EWH_TEST_DOMAINS "LO-HI", else 20..229."""
    if not text:
        return range(20, 230)
    try:
        lo, hi = (int(x) for x in text.split("-"))
    except ValueError:
        raise ValueError(f"EWH_TEST_DOMAINS must be LO-HI (e.g. 100-140), got {text!r}") from None
    if not 0 <= lo <= hi <= 232:
        raise ValueError(f"EWH_TEST_DOMAINS {text!r}: ids must satisfy 0 <= LO <= HI <= 232 (Fast DDS)")
    return range(lo, hi + 1)


def worker_slice(domains: range, worker: str | None, count: str | None) -> range:
    """The part of `domains` of pytest-xdist worker `worker` ("gw1") of `count`; all of it
    outside xdist."""
    if not worker:
        return domains
    k, n = int(worker.removeprefix("gw")), int(count)
    size = len(domains) // n
    if size == 0:
        raise ValueError(f"EWH_TEST_DOMAINS: {len(domains)} ids cannot be shared by {n} test workers")
    return domains[k * size:(k + 1) * size]


_DOMAINS = worker_slice(domain_range(os.environ.get("EWH_TEST_DOMAINS")),
                        os.environ.get("PYTEST_XDIST_WORKER"), os.environ.get("PYTEST_XDIST_WORKER_COUNT"))
_start = os.getpid() % len(_DOMAINS)
_domains = itertools.count(1)
os.environ["ROS_DOMAIN_ID"] = str(_DOMAINS[_start])  # for tests that take no fixture


@pytest.fixture(scope="session")
def quick_grid(tmp_path_factory):
    """The experiment's quick grid, run once per session on the local executor: (report folder,
    work folder, runs.csv rows as dicts). test_experiment checks it and compares
    Ray's grid with it."""
    import csv

    from ewh_control.experiment.grid import run_grid

    out, work = tmp_path_factory.mktemp("report"), tmp_path_factory.mktemp("work")
    run_grid("quick", out, work, jobs=2)
    with open(out / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return out, work, rows


@pytest.fixture
def ros_domain(monkeypatch):
    """A ROS domain of the suite's range that no other test of this run uses (until it wraps)."""
    domain = _DOMAINS[(_start + next(_domains)) % len(_DOMAINS)]
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    return domain


def _shm_files() -> set[str]:
    return {p.name for p in Path("/dev/shm").glob("*fastrtps*")}


def _shm_in_use() -> set[str]:
    """/dev/shm files a live process still uses: mapped or held open by another process, or
    locked by any (a Fast DDS port's `_el` lock file is only open and flock()ed, never mapped:
    deleting it lets a new participant take a live port; a lock is released with its process)."""
    used = set()
    locked = {line.split()[5].rsplit(":", 1)[-1] for line in Path("/proc/locks").read_text().splitlines()
              if len(line.split()) > 5}
    for path in Path("/dev/shm").glob("*fastrtps*"):
        try:
            if str(path.stat().st_ino) in locked:
                used.add(path.name)
        except OSError:
            continue
    for proc in Path("/proc").glob("[0-9]*"):
        if proc.name == str(os.getpid()):
            continue
        try:
            used |= {line.rsplit("/", 1)[-1].strip() for line in (proc / "maps").read_text().splitlines()
                     if "/dev/shm/" in line}
            for fd in (proc / "fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("/dev/shm/"):
                    used.add(target.rsplit("/", 1)[-1])
        except OSError:
            continue
    return used


def _shm_leftovers(new: set[str], used: set[str]) -> set[str]:
    """Of the files `new` since a test began, those no live process uses: a segment or port only
    with its lock files and mutex, all unused (Fast DDS's own rule for a dead owner's port)."""
    def family(name: str) -> str:
        base = name.removeprefix("sem.").removesuffix("_mutex")
        return base.removesuffix("_el").removesuffix("_sl")

    busy = {family(name) for name in used}
    return {name for name in new if family(name) not in busy}


@pytest.fixture
def dds_shm_cleanup():
    """Remove the Fast DDS shared-memory files that processes this test SIGKILLed left behind:
    new ones of which no live process uses any file of the same segment or port (this process's
    mappings do not count: its ROS is shut down by then but it still maps segments it shared
    with the killed process)."""
    before = _shm_files()
    yield
    for name in _shm_leftovers(_shm_files() - before, _shm_in_use()):
        Path("/dev/shm", name).unlink(missing_ok=True)


# --- MQTT: a real mosquitto on 127.0.0.1, a Shelly-like heater on it, the nodes under test -------
# (shared by test_bridge and test_home_assistant; a test that needs the broker takes a fixture
# below, which skips that test alone when mosquitto is not installed)

ROOT = Path(__file__).resolve().parents[1]
SBIN = "/usr/local/sbin:/usr/sbin:/sbin"   # where Debian keeps mosquitto, often not on a user's PATH


def find_program(name: str) -> str | None:
    """`name` on PATH, else in the sbin directories; None when it is not installed."""
    return shutil.which(name) or shutil.which(name, path=SBIN)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Broker:
    """mosquitto on 127.0.0.1 only, with user `user` and `password`; stop() and start() cut and
    restore it (same port)."""

    user, password = "ewh", "heater-test-pw"

    def __init__(self, programs: tuple[str, str], tmp_path: Path, tls: dict | None = None):
        self.mosquitto, passwd = programs
        self.port = free_port()
        passwords = tmp_path / "mosquitto.passwd"
        subprocess.run([passwd, "-c", "-b", str(passwords), self.user, self.password], check=True,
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
        self.proc = subprocess.Popen([self.mosquitto, "-c", str(self.conf)], stdout=self.log, stderr=self.log)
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


@pytest.fixture
def mosquitto() -> tuple[str, str]:
    """The paths of mosquitto and mosquitto_passwd; skips the test when either is missing."""
    programs = find_program("mosquitto"), find_program("mosquitto_passwd")
    if None in programs:
        pytest.skip("mosquitto is not installed (apt-get install mosquitto)")
    return programs


@pytest.fixture
def mqtt_broker(mosquitto, tmp_path):
    """start(tls=None): a started Broker (mosquitto options in `tls`); all stopped at the end."""
    brokers = []

    def start(tls: dict | None = None) -> Broker:
        broker = Broker(mosquitto, tmp_path, tls)
        brokers.append(broker)
        broker.start()
        return broker

    yield start
    for broker in brokers:
        broker.stop()
        broker.log.close()


@pytest.fixture
def bridge_yaml(tmp_path):
    """write(broker, data, **broker_keys): the bridge YAML of `data` on the test broker (its user,
    a password file, fast reconnects), as tmp_path/heater.yaml."""
    def write(broker: Broker, data: dict, **broker_keys) -> Path:
        (tmp_path / "pw").write_text(broker.password + "\n")
        data["broker"] = {"host": "127.0.0.1", "port": broker.port, "username": broker.user,
                          "password_file": str(tmp_path / "pw"), "keepalive_s": 5,
                          "reconnect_min_s": 0.2, "reconnect_max_s": 1.0, **broker_keys}
        path = tmp_path / "heater.yaml"
        path.write_text(yaml.safe_dump(data, allow_unicode=True))
        return path

    return write


class Processes:
    """Nodes and tools run as a user would: `python -m MODULE`, stderr to a log file."""

    def __init__(self):
        self.started: list[subprocess.Popen] = []

    def node(self, module: str, log: Path, *params: str) -> subprocess.Popen:
        """`python -m module --ros-args -p PARAM ...`."""
        cmd = [sys.executable, "-m", module, "--ros-args"]
        for p in params:
            cmd += ["-p", p]
        return self.run(cmd, log)

    def run(self, cmd: list[str], log: Path, stdout=subprocess.DEVNULL) -> subprocess.Popen:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=stdout, stderr=open(log, "ab"))
        self.started.append(proc)
        return proc

    @staticmethod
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
                proc.wait()


@pytest.fixture
def processes():
    """A Processes; whatever is still running at the end is stopped (SIGINT, then SIGKILL)."""
    procs = Processes()
    yield procs
    procs.stop(*procs.started)


SHELLY_PREFIX = "shellyplus1pm-ewh"   # the topic prefix of ewh_control/hardware/config/shelly_plus_1pm.yaml
HEATER_SPEEDUP = 450.0                # simulated seconds per wall second
OUTAGE_STEPS = 30                     # a broker outage lasts 15 simulated minutes (MqttHeater)


class MqttHeater:
    """The plant on wall time behind a Shelly Gen2 relay and add-on probe: obeys
    <prefix>/command/switch:0, publishes <prefix>/status/switch:0 and temperature:100, one 30 s
    step every 30 / HEATER_SPEEDUP wall seconds; `received` keeps each relay command with the
    monotonic time it arrived, `subscribed` counts the broker's acknowledgements of its command
    subscription (one per connect).

    `paced`: the tank's clock runs in its own simulated time, one step at most per reading the
    bridge has taken (`on_bridge_state`, the bridge's /ewh/state carrying the reading just
    published); until then the same status goes out again each step period. A real tank runs
    in real time, where a bridge stalled for a second by a busy machine misses nothing; at 450x a
    second would be 7.5 simulated minutes without a fail-safe. So the tank waits for its
    fail-safe (and, at the start, for the bridge to come up). Cut from the broker, nothing can
    read or switch it: it runs on unpaced for OUTAGE_STEPS (an outage of that simulated length,
    however long the machine takes to restore it), then stands still until it is back.
    (ewh_control.hardware.virtual_heater is the unpaced one users run.)"""

    def __init__(self, broker: Broker, draw_l_per_h: float = 40.0, t_init_c: float = 50.0, paced: bool = False):
        from ewh_sim.plant import Plant
        from ewh_sim.tank import TankParams

        self.params = TankParams(step_s=30.0, substep_s=30.0)
        self.plant = Plant(self.params, t_init_c=t_init_c)
        self.draw_l = draw_l_per_h * self.params.step_s / 3600.0
        self.relay = 0
        self.commands = 0
        self.received: list[tuple[float, str]] = []
        self.subscribed = 0
        self.log: list[tuple[float, float, int]] = []   # (monotonic s, T_b, relay), one per step
        self.paced = paced
        self.published_c = math.nan   # the reading last published (as the bridge parses it)
        self.taken = threading.Event()
        self.outage_left = 0          # unpaced steps left while cut from the broker
        self.stop = threading.Event()
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="test-heater")
        self.client.username_pw_set(broker.user, broker.password)
        self.client.reconnect_delay_set(0.1, 0.5)
        self.client.on_connect = self.on_connect
        self.client.on_disconnect = self.on_disconnect
        self.client.on_message = self.on_message
        self.client.on_subscribe = self.on_subscribe
        self.client.connect_async("127.0.0.1", broker.port, keepalive=5)
        self.client.loop_start()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def on_connect(self, client, userdata, flags, reason, properties):
        self.outage_left = 0
        client.subscribe(f"{SHELLY_PREFIX}/command/switch:0", qos=1)

    def on_subscribe(self, client, userdata, mid, reasons, properties):
        self.subscribed += 1

    def on_disconnect(self, client, userdata, flags, reason, properties):
        self.outage_left = OUTAGE_STEPS

    def on_message(self, client, userdata, msg):
        word = msg.payload.decode()
        self.received.append((time.monotonic(), word))
        if word in ("on", "off"):
            self.relay = int(word == "on")
            self.commands += 1

    def on_bridge_state(self, values: dict) -> None:
        """The bridge's /ewh/state record: it has taken the reading published last."""
        if values["t_backup_c"] == self.published_c:
            self.taken.set()

    def run(self):
        dt = self.params.step_s / HEATER_SPEEDUP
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
            self.client.publish(f"{SHELLY_PREFIX}/status/temperature:100",
                                json.dumps({"id": 100, "tC": self.published_c, "tF": round(t_b * 1.8 + 32, 2)}))
            self.client.publish(f"{SHELLY_PREFIX}/status/switch:0", json.dumps(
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


@pytest.fixture
def mqtt_heater():
    """start(broker, **MqttHeater options): a Shelly-like simulated heater on `broker`; closed at the end."""
    heaters = []

    def start(broker: Broker, **options) -> MqttHeater:
        heaters.append(MqttHeater(broker, **options))
        return heaters[-1]

    yield start
    for heater in heaters:
        heater.close()


# --- the ROS loop and the launcher, as several test modules drive them ------------------------

ABORTS = ("Traceback", "terminate called", "Fatal Python error", "KeyboardInterrupt", "Aborted")
PROGRESS = re.compile(r"simulating: +\d+%\|[^|]*\| (\d+)/(\d+) steps, at (\d{4}-\d\d-\d\d \d\d:\d\d) "
                      r"\[[\d:]+<[\d:?]+, +[\d.?]+ ?(step/s|s/step)\]")


class ChildOutput:
    """Collects a stream of a child process in a thread, so a test can wait for a pattern."""

    def __init__(self, stream):
        self.text, self.lock = "", threading.Lock()
        self.thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self.thread.start()

    def _read(self, stream) -> None:
        for chunk in iter(lambda: stream.read1(4096) if hasattr(stream, "read1") else stream.read(1), b""):
            with self.lock:
                self.text += chunk.decode(errors="replace")

    def wait_for(self, predicate, timeout_s: float, what: str):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                found = predicate(self.text)
            if found:
                return found
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting for {what}; output so far:\n{self.text[-3000:]}")


@pytest.fixture
def launcher_output():
    """(ChildOutput, PROGRESS, ABORTS): watch a launcher's stream, read its progress bar, and the
    words that mean a process died badly."""
    return ChildOutput, PROGRESS, ABORTS


@pytest.fixture
def ros_run():
    """run(scenario, one_process, first_day=0, days=2, **plant params) -> the launcher's ROS run
    of `scenario` (trace, the tariff monitor's last summary, ...), on the test's domain."""
    from ewh_control.launch.run import run_ros
    from ewh_control.launch.single import node_parameters

    def run(scenario, one_process, first_day=0.0, days=2.0, **plant):
        args = SimpleNamespace(house="default", seed=0, first_day=first_day, days=days, step_timeout=1.0)
        params = node_parameters(scenario, args)
        params["plant"].update(plant)
        result = run_ros(scenario, params, one_process, timeout=120.0, log_level="warn")
        assert result is not None, "the ROS run did not complete"
        return result

    return run


@pytest.fixture
def run_node():
    """run(module, *params) -> the finished process of one node started with `-p` params."""
    def run(module, *params):
        cmd = [sys.executable, "-m", module, "--ros-args"]
        for p in params:
            cmd += ["-p", p]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=ROOT)

    return run


# --- the optimum's yardstick: every schedule through the plant --------------------------------

@pytest.fixture
def brute_force():
    """best(house, t_init_c) -> (lowest bill [EUR], its schedule) over every on/off schedule the
    backup H never overrides (T_b above T_min at every step start, below T_max where it heats),
    each through the two-layer plant and the TariffMeter with the default tank, band and tariff."""
    import itertools

    import numpy as np

    from ewh_sim.comfort import ComfortBand
    from ewh_sim.tank import TankParams, TwoLayerTank
    from tariff_monitor.tariff import TariffMeter, TariffParams

    band, tank_params, tariff = ComfortBand(), TankParams(), TariffParams()

    def best(house, t_init_c: float):
        n = len(house)
        schedules = np.array(list(itertools.product((0, 1), repeat=n)), dtype=np.int8)
        tank = TwoLayerTank(tank_params, n=len(schedules), t_init_c=t_init_c)
        p = np.zeros(schedules.shape)
        ok = np.ones(len(schedules), dtype=bool)
        for k in range(n):
            t_b = tank.t_backup_c
            ok &= (t_b > band.t_min_c) & ((schedules[:, k] == 0) | (t_b < band.t_max_c))
            p[:, k] = tank.step(schedules[:, k], house.draw_l[k]).p_el_w
        ok &= tank.t_backup_c > band.t_min_c
        stamps = house.start_s + house.step_s * np.arange(n)
        bills = np.full(len(schedules), np.inf)
        for i in np.flatnonzero(ok):
            meter = TariffMeter(tariff, step_s=house.step_s)
            meter.add_many(stamps, p[i], house.load_w, house.pv_w)
            bills[i] = meter.bill().total_eur
        i = int(np.argmin(bills))
        return float(bills[i]), schedules[i]

    return best

