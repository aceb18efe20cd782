"""A virtual heater: the plant's physics behind a Shelly Plus 1PM's MQTT topics, on the wall clock,
to try the real-heater path (mqtt_bridge, agent, Home Assistant) without hardware.

    python -m ewh_control.hardware.virtual_heater [--config YAML] [--host H] [--port P] [--speedup X]

It plays the device that a bridge YAML describes (default config/virtual_heater.yaml: the topics of
shelly_plus_1pm.yaml on a password-free broker at 127.0.0.1:1883), so the bridge given the same
file finds what it expects: the device obeys `relay.command_topic` (payload_on / payload_off) and
publishes the relay state, the element power and T_b (and T_top if configured) in the file's own
topics, fields and units. Like a Shelly it publishes a status when it changes (relay, power, a
temperature by 0.1 C), when asked (the `poll` message) and at least every --report-s.

The tank is ewh_sim's two-layer model (200 L, 2.4 kW, T_b the mid-height probe of Eq. 10); every
TICK_S wall seconds it steps TICK_S x --speedup simulated seconds with the relay state of that
moment. Hot water is drawn as ewh_sim.dhw's DHWcalc-style profile on the simulated local time
(--daily-l), or as a steady flow (--draw-l-per-h). The clock is the wall clock: after a stall the
tank catches up, as a real one does not wait for its controller.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np

from ewh_control.hardware.bridge_config import BridgeConfig, BridgeConfigError, load_config
from ewh_control.hardware.mqtt_client import mqtt_client, paho_problem
from ewh_sim.dhw import STEP_S, draws_l

CONFIG = Path(__file__).with_name("config") / "virtual_heater.yaml"
TICK_S = 0.2            # wall seconds per tank step
WEEK_S = 7 * 86400
DAILY_DRAW_L = 190.0    # ewh_sim.household's long-run mean draw
STATUS_EVERY_S = 60.0   # wall seconds between status lines on stdout
REPORT_C = 0.1          # a temperature change the device reports at once (C)
LOCAL_TZ = ZoneInfo("Europe/Brussels")


@dataclass(frozen=True)
class Device:
    """The MQTT side of the device a bridge config describes (pure: payloads in, payloads out)."""

    config: BridgeConfig

    def __post_init__(self) -> None:
        # refuses at start what it could not publish
        self.statuses({"relay_state": 0, "power": 0.0, "t_backup": 50.0, "t_top": 50.0})

    def subscriptions(self) -> list[str]:
        poll = self.config.poll
        return [self.config.relay.command_topic] + ([poll.topic] if poll is not None else [])

    def command(self, topic: str, payload: bytes) -> str | None:
        """"on", "off" or "poll" for a message the device obeys, else None."""
        text = payload.decode("utf-8", "replace").strip()
        relay, poll = self.config.relay, self.config.poll
        if topic == relay.command_topic and text in (relay.payload_on, relay.payload_off):
            return "on" if text == relay.payload_on else "off"
        if poll is not None and topic == poll.topic and text == poll.payload:
            return "poll"
        return None

    def statuses(self, values: dict[str, float]) -> dict[str, bytes]:
        """Topic -> payload of `values` (relay_state 0/1, power W, t_backup and t_top C), each in
        its source's field and unit; a topic holds one JSON document or one plain value."""
        docs: dict[str, object] = {}
        for name, source in self.config.sources().items():
            value = values[name]
            if name == "relay_state":
                value = bool(value) if source.field else ("ON" if value else "OFF")
            elif source.unit == "F":
                value = round(value * 9.0 / 5.0 + 32.0, 1)
            elif source.unit == "kW":
                value = round(value / 1000.0, 4)
            else:
                value = round(value, 1)
            if source.field is None:
                if source.topic in docs:
                    raise ValueError(f"{name} and another value share topic {source.topic!r} without "
                                     "fields: a device cannot publish both there")
                docs[source.topic] = value
                continue
            doc = docs.setdefault(source.topic, {})
            try:
                _put(doc, source.field.split("."), value)
            except (TypeError, ValueError):
                raise ValueError(f"{name}: field {source.field!r} of topic {source.topic!r} clashes with "
                                 "another value on that topic") from None
        return {topic: (json.dumps(doc) if isinstance(doc, (dict, list)) else str(doc)).encode()
                for topic, doc in docs.items()}


def _put(doc: dict, keys: list[str], value) -> None:
    """Set the dot path `keys` in `doc`, making the dicts (lists, for digit keys) on the way;
    ValueError when another value holds the path."""
    node = doc
    for key, child in zip(keys, keys[1:] + [None]):
        if isinstance(node, list):
            slot = int(key)
            node.extend([None] * (slot + 1 - len(node)))
        elif isinstance(node, dict):
            slot = key
        else:
            raise ValueError(key)
        held = node[slot] if isinstance(node, list) else node.get(slot)
        if child is None:
            if held is not None:
                raise ValueError(key)
            node[slot] = value
            return
        if held is None:
            node[slot] = held = [] if child.isdigit() else {}
        node = held


class Draws:
    """Hot water drawn (L) between two simulated instants: steady, or ewh_sim.dhw's 15-min profile
    (generated a week at a time from the simulation's start, linear within each 15 min)."""

    def __init__(self, start_s: float, daily_l: float, steady_l_per_h: float | None, seed: int):
        self.start_s, self.daily_l, self.steady, self.seed = start_s, daily_l, steady_l_per_h, seed
        self.weeks: dict[int, np.ndarray] = {}   # week -> litres drawn by each 15 min boundary

    def litres(self, t0_s: float, t1_s: float) -> float:
        if self.steady is not None:
            return self.steady * (t1_s - t0_s) / 3600.0
        return self._drawn(t1_s) - self._drawn(t0_s)

    def _drawn(self, t_s: float) -> float:
        """Litres drawn from the start to `t_s`."""
        week, into = divmod(t_s - self.start_s, WEEK_S)
        week = int(week)
        if week not in self.weeks:   # keep the week before: a step may straddle the two
            start = datetime.fromtimestamp(self.start_s + week * WEEK_S, LOCAL_TZ)
            litres = draws_l(start, 7, self.daily_l, np.random.SeedSequence([self.seed, week]))
            self.weeks = {k: v for k, v in self.weeks.items() if k == week - 1}
            self.weeks[week] = np.concatenate([[0.0], np.cumsum(litres)])
        cum = self.weeks[week]
        i, frac = divmod(into / STEP_S, 1.0)
        i = min(int(i), len(cum) - 2)
        return week * 7 * self.daily_l + cum[i] + frac * (cum[i + 1] - cum[i])


class Tank:
    """The plant on a simulated clock running `speedup` times the wall clock, from `start_s`."""

    def __init__(self, speedup: float, t_init_c: float, draws: Draws, start_s: float):
        from ewh_sim.plant import Plant
        from ewh_sim.tank import TankParams

        step_s = TICK_S * speedup
        self.params = TankParams(step_s=step_s, substep_s=step_s / math.ceil(step_s / 60.0))
        self.plant, self.draws = Plant(self.params, t_init_c), draws
        self.sim_s, self.power_w, self.drawn_l = start_s, 0.0, 0.0

    def step(self, relay: int) -> None:
        t1 = self.sim_s + self.params.step_s
        draw_l, _ = self.plant.admissible_draw_l(self.draws.litres(self.sim_s, t1))
        self.power_w = self.plant.step(self.sim_s, relay, draw_l)["p_ewh_w"]
        self.sim_s, self.drawn_l = t1, self.drawn_l + draw_l

    def values(self, relay: int) -> dict[str, float]:
        r = self.plant.readings(self.sim_s)
        return {"relay_state": relay, "power": self.power_w, "t_backup": r["t_backup_c"], "t_top": r["t_top_c"]}


def positive(limit: float):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (math.isfinite(value) and 0 < value <= limit):
            raise argparse.ArgumentTypeError(f"must be within (0, {limit:g}], got {text}")
        return value
    return parse


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m ewh_control.hardware.virtual_heater",
        description="A simulated water heater behind a Shelly Plus 1PM's MQTT topics (the plant's physics on "
                    "the wall clock), to try mqtt_bridge, the agent and Home Assistant without hardware. "
                    "Ctrl-C stops it.")
    p.add_argument("--config", type=Path, default=CONFIG,
                   help="bridge YAML whose device it plays and whose broker it uses (default: %(default)s)")
    p.add_argument("--host", help="MQTT broker host (default: the config's broker.host)")
    p.add_argument("--port", type=int, help="MQTT broker port (default: the config's broker.port)")
    p.add_argument("--client-id", default="ewh-virtual-heater", help="MQTT client id (default: %(default)s)")
    p.add_argument("--speedup", type=positive(3600.0), default=1.0,
                   help="simulated seconds per wall second, up to 3600 (default: 1, real time; with 60, run the "
                        "agent with -p period_s:=15.0 to keep one decision per simulated quarter hour)")
    p.add_argument("--t-init-c", type=positive(99.0), default=50.0, help="tank temperature at start (C)")
    draws = p.add_mutually_exclusive_group()
    draws.add_argument("--daily-l", type=positive(2000.0), default=DAILY_DRAW_L,
                       help="hot water drawn per simulated day, DHWcalc-style profile (L, default: %(default)g)")
    draws.add_argument("--draw-l-per-h", type=positive(1000.0), help="a steady draw instead (L/h)")
    p.add_argument("--seed", type=int, default=0, help="seed of the draw profile (default: 0)")
    p.add_argument("--report-s", type=positive(3600.0), default=30.0,
                   help="publish every status at least this often (wall s, default: %(default)g)")
    args = p.parse_args(argv)
    if args.port is not None and not 0 < args.port < 65536:
        p.error(f"argument --port: must be within 1..65535, got {args.port}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    problem = paho_problem()
    try:
        if problem is not None:
            raise ValueError(problem)
        config = load_config(args.config)
        device = Device(config)
    except (BridgeConfigError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    broker = config.broker
    host, port = args.host or broker.host, args.port or broker.port
    events: queue.SimpleQueue = queue.SimpleQueue()
    client = mqtt_client(broker, args.client_id, lambda *event: events.put(event))
    try:
        client.connect(host, port, broker.keepalive_s)
    except OSError as err:
        print(f"error: cannot reach the MQTT broker at {host}:{port}: {err.strerror or err} (start mosquitto, "
              "or give --host/--port)", file=sys.stderr)
        return 1
    client.loop_start()
    try:
        return VirtualHeater(args, device, client, events, stop).run(f"{host}:{port}")
    finally:
        client.disconnect()
        client.loop_stop()


class VirtualHeater:
    """The device's loop: MQTT events in (queued by paho's thread), tank steps, statuses out."""

    def __init__(self, args, device: Device, client, events: queue.SimpleQueue, stop: threading.Event):
        self.args, self.device, self.client, self.events, self.stop = args, device, client, events, stop
        start_s = time.time()
        draws = Draws(start_s, args.daily_l, args.draw_l_per_h, args.seed)
        self.tank = Tank(args.speedup, args.t_init_c, draws, start_s)
        self.relay = 0
        self.sent: dict[str, bytes] = {}
        self.sent_t = {"t_backup": math.nan, "t_top": math.nan}
        self.reported_at = -math.inf

    def run(self, where: str) -> int:
        if not self._connected(where):
            return 0 if self.stop.is_set() else 1
        print(f"virtual heater of {self.args.config}: obeys {self.device.config.relay.command_topic}, "
              f"{self.args.speedup:g} simulated s per wall s; Ctrl-C stops it", flush=True)
        t0 = next_line = time.monotonic()
        steps = 0
        while not self.stop.is_set():
            self._handle_events(where)
            due = int((time.monotonic() - t0) / TICK_S)
            for _ in range(due - steps):   # after a stall the tank catches up: it runs on the wall clock
                self.tank.step(self.relay)
            steps = max(steps, due)
            self._publish(time.monotonic())
            if time.monotonic() >= next_line:
                self._say("status")
                next_line += STATUS_EVERY_S
            self.stop.wait(max(0.0, t0 + (steps + 1) * TICK_S - time.monotonic()))
        self._say("stopped")
        return 0

    def _connected(self, where: str) -> bool:
        """Wait for the broker's answer to the first connect; False (said why) if refused or silent."""
        deadline = time.monotonic() + 10.0
        while not self.stop.is_set() and time.monotonic() < deadline:
            try:
                kind, *event = self.events.get(timeout=0.1)
            except queue.Empty:
                continue
            if kind == "connect" and not event[0].is_failure:
                self.events.put((kind, *event))   # subscribe and announce in the loop
                return True
            if kind == "connect":
                print(f"error: the MQTT broker at {where} refused the connection: {event[0]}", file=sys.stderr)
                return False
        if not self.stop.is_set():
            print(f"error: the MQTT broker at {where} did not answer within 10 s", file=sys.stderr)
        return False

    def _handle_events(self, where: str) -> None:
        while True:
            try:
                kind, *event = self.events.get_nowait()
            except queue.Empty:
                return
            if kind == "connect" and not event[0].is_failure:
                for topic in self.device.subscriptions():
                    self.client.subscribe(topic, qos=1)
                self.sent = {}   # everything again on a new connection
                print(f"connected to the MQTT broker at {where}", flush=True)
            elif kind in ("connect", "disconnect"):
                print(f"MQTT broker at {where}: {event[0]}; reconnecting", flush=True)
            else:
                command = self.device.command(*event)
                if command == "poll":
                    self.sent = {}
                elif command is not None and int(command == "on") != self.relay:
                    self.relay = int(command == "on")
                    self._say(f"relay {command}", power=False)   # the element follows at the next step

    def _publish(self, mono_s: float) -> None:
        """Each status that changed (a temperature by REPORT_C or more), all every --report-s."""
        values = self.tank.values(self.relay)
        every = mono_s - self.reported_at >= self.args.report_s
        if every:
            self.sent, self.reported_at = {}, mono_s
        for key in self.sent_t:   # small temperature moves wait, as on a real probe
            if abs(values[key] - self.sent_t[key]) < REPORT_C and self.sent:
                values[key] = self.sent_t[key]
        for topic, payload in self.device.statuses(values).items():
            if self.sent.get(topic) != payload:
                self.client.publish(topic, payload, qos=0)
                self.sent[topic] = payload
        self.sent_t = {key: values[key] for key in self.sent_t}

    def _say(self, what: str, power: bool = True) -> None:
        v = self.tank.values(self.relay)
        clock = datetime.fromtimestamp(self.tank.sim_s, LOCAL_TZ).strftime("%Y-%m-%d %H:%M")
        element = f", element {v['power']:.0f} W, drawn {self.tank.drawn_l:.0f} L" if power else ""
        print(f"{what}: simulated {clock}, T_b {v['t_backup']:.1f} C, T_top {v['t_top']:.1f} C{element}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
