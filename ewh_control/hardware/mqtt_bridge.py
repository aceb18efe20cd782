"""MQTT bridge node: the real heater's relay and sensors on one side, the ROS topics on the other.

In: the device's temperature(s), relay state and element power over MQTT (topics, payloads and
units from the YAML file of the `config` parameter, see ewh_control.hardware.bridge_config). Out on ROS:
/ewh/state (each temperature as it arrives, stamped with the wall time), the heater record, and a
fallback event at each fail-safe mode change. In from ROS: the agent's /ewh/command. Out on MQTT:
the relay command that ewh_control.hardware.failsafe decides every `tick_s`, sent when its
`RelayLink` says so (a change, every `republish_s`, after a reconnect, on a relay mismatch).
paho's network thread reconnects with exponential back-off (`reconnect_min_s` doubling up to
`reconnect_max_s`); its callbacks only queue what arrived, and the ROS timer does all the work,
so there is a single thread of control.

While the broker is unreachable no command can reach the relay: the device keeps its last state
(see docs/connect-your-heater.md for the device-side guard); the bridge logs the loss, and on
reconnect re-sends the command and asks the device for fresh readings at once.
"""

from __future__ import annotations

import json
import math
import queue
import ssl
import time
from importlib.metadata import PackageNotFoundError, version

import paho.mqtt.client as mqtt
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from ewh_control.hardware.bridge_config import BridgeConfig, BridgeConfigError, load_config
from ewh_control.hardware import ha_discovery as ha
from ewh_control.hardware.failsafe import Failsafe, FailsafeParams, Mode, Output, RelayLink
from ewh_sim.comfort import ComfortBand
from msg_schemas.contract import EWH_COMMAND, EWH_STATE, TARIFF
from msg_schemas.convert import to_msg
from msg_schemas.hardware import FALLBACK, HEATER, live
from msg_schemas.rosnode import (
    dataclass_from_params,
    declare,
    parameters_declared,
    record_publisher,
    record_subscription,
    run,
)


def mqtt_client(config: BridgeConfig, on_event) -> mqtt.Client:
    """A paho client set up from the config; `on_event(kind, *args)` gets connects, losses, messages."""
    b = config.broker
    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=b.client_id)
    if b.username is not None:
        client.username_pw_set(b.username, b.password)
    if b.tls is not None:
        client.tls_set(ca_certs=b.tls.ca_certs, certfile=b.tls.certfile, keyfile=b.tls.keyfile,
                       cert_reqs=ssl.CERT_REQUIRED)
        client.tls_insecure_set(b.tls.insecure)
    client.reconnect_delay_set(b.reconnect_min_s, b.reconnect_max_s)
    client.on_connect = lambda c, userdata, flags, reason, props: on_event("connect", reason)
    client.on_disconnect = lambda c, userdata, flags, reason, props: on_event("disconnect", reason)
    client.on_message = lambda c, userdata, msg: on_event("message", msg.topic, msg.payload)
    return client


class MqttBridgeNode(Node):
    def __init__(self, **kwargs):
        super().__init__("ewh_mqtt_bridge", **kwargs)
        path = declare(self, "config", "", "bridge YAML file: broker, MQTT topics, payloads, units")
        self.band = dataclass_from_params(self, ComfortBand)
        self.failsafe = Failsafe(self.band, dataclass_from_params(self, FailsafeParams))
        tick_s = declare(self, "tick_s", 0.5, "fail-safe check period (s)")
        parameters_declared(self)
        if not path:
            raise ValueError("parameter config: name the bridge YAML file "
                             "(e.g. ewh_control/hardware/config/shelly_plus_1pm.yaml)")
        try:
            self.config = load_config(path)
        except BridgeConfigError as err:
            raise ValueError(f"parameter config: {err}") from None
        if not tick_s > 0:
            raise ValueError(f"parameter tick_s must be > 0, got {tick_s}")

        self.state_pub = record_publisher(self, live(EWH_STATE))
        self.heater_pub = record_publisher(self, HEATER)
        self.fallback_pub = record_publisher(self, FALLBACK)
        self.command_sub = record_subscription(self, live(EWH_COMMAND), self.on_command)
        self.routes: dict[str, list[str]] = {}
        for name, source in self.config.sources().items():
            self.routes.setdefault(source.topic, []).append(name)
        self.latest: dict[str, tuple[float, float]] = {}   # name -> (wall stamp_s, value)
        self.command: tuple[float, int, bool] | None = None   # (stamp_s, u, agent fell back)
        self.mode: Mode | None = None
        self.link = RelayLink(self.config.relay.republish_s, self.failsafe.params.reading_timeout_s)
        self.polled_at = -math.inf
        self.connected = False
        self.events: queue.SimpleQueue = queue.SimpleQueue()
        # Home Assistant (optional): the agent's last record, the pause switch, the tariff
        self.agent_command: dict | None = None
        self.paused, self.pause_known = False, False
        self.tariff: dict | None = None
        self.ha_sent: dict[str, str] = {}     # state topic -> last payload published
        if self.config.home_assistant is not None:
            self.tariff_sub = record_subscription(self, live(TARIFF), self.on_tariff)

        self.client = mqtt_client(self.config, lambda *event: self.events.put(event))
        if self.config.home_assistant is not None:
            self.client.will_set(ha.bridge_availability(self.config.home_assistant), ha.OFFLINE,
                                 qos=1, retain=True)
        b = self.config.broker
        self.client.connect_async(b.host, b.port, b.keepalive_s)
        self.client.loop_start()
        self.timer = self.create_timer(tick_s, self.on_tick, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def on_command(self, values: dict) -> None:
        if math.isfinite(values["u"]):
            self.command = (values["stamp_s"], int(values["u"]), values["fallback"] != 0.0)
            self.agent_command = values

    def on_tariff(self, values: dict) -> None:
        if self.tariff is None or values["stamp_s"] >= self.tariff["stamp_s"]:
            self.tariff = values

    def on_tick(self) -> None:
        while True:
            try:
                kind, *args = self.events.get_nowait()
            except queue.Empty:
                break
            getattr(self, f"on_mqtt_{kind}")(*args)
        now = time.time()
        reading = self.latest.get("t_backup")
        out = self.pause_override(self.failsafe.step(now, reading, self.command))
        if out.mode != self.mode:
            self.publish_fallback(now, out, reading)
        if self.connected and self.link.due(out, time.monotonic(), now, self.latest.get("relay_state")):
            relay = self.config.relay
            self.client.publish(relay.command_topic, relay.payload_on if out.u else relay.payload_off,
                                qos=relay.qos, retain=relay.retain)
            if self.link.mark_sent(out.u, time.monotonic()):
                self.publish_heater(now)
        poll = self.config.poll
        if self.connected and poll is not None and time.monotonic() - self.polled_at >= poll.interval_s:
            self.client.publish(poll.topic, poll.payload, qos=1)
            self.polled_at = time.monotonic()
        self.publish_home_assistant(now, out)

    def on_mqtt_connect(self, reason) -> None:
        if reason.is_failure:
            self.get_logger().error(f"MQTT broker refused the connection: {reason}")
            return
        self.connected, self.polled_at = True, -math.inf   # re-send the command, ask for readings now
        self.link.reconnected(time.monotonic())
        b = self.config.broker
        self.get_logger().info(f"connected to MQTT broker {b.host}:{b.port}")
        for topic in self.routes:
            self.client.subscribe(topic, qos=1)
        self.announce()

    def on_mqtt_disconnect(self, reason) -> None:
        self.connected = False
        b = self.config.broker
        self.get_logger().warning(
            f"lost MQTT broker {b.host}:{b.port} ({reason}); the relay keeps its last state until "
            f"reconnected (retrying every {b.reconnect_min_s:g} s doubling to {b.reconnect_max_s:g} s)")

    def on_mqtt_message(self, topic: str, payload: bytes) -> None:
        if self.on_home_assistant_message(topic, payload):
            return
        now = time.time()
        sources = self.config.sources()
        names = self.routes.get(topic, ())
        for name in names:
            source = sources[name]
            value = source.switch_state(payload) if name == "relay_state" else source.value(payload)
            self.latest[name] = (now, value)
        if {"t_backup", "t_top"} & set(names):
            self.publish_state(now)
        if {"relay_state", "power"} & set(names):
            self.publish_heater(now)

    def publish_state(self, now: float) -> None:
        t_b = self.latest.get("t_backup", (now, math.nan))[1]
        t_top = self.latest["t_top"][1] if "t_top" in self.latest else t_b
        self.state_pub.publish(to_msg(live(EWH_STATE), {
            "stamp_s": now, "t_top_c": t_top, "t_bottom_c": t_b, "t_backup_c": t_b,
            "t_mean_c": (t_top + t_b) / 2.0}))

    def publish_heater(self, now: float) -> None:
        self.heater_pub.publish(to_msg(HEATER, {
            "stamp_s": now, "relay_on": self.latest.get("relay_state", (now, math.nan))[1],
            "p_ewh_w": self.latest.get("power", (now, math.nan))[1],
            "u": self.failsafe.u, "mode": float(self.mode if self.mode is not None else math.nan)}))

    def publish_fallback(self, now: float, out, reading) -> None:
        previous, self.mode = self.mode, out.mode
        if out.mode == Mode.AGENT:   # rclpy wants one severity per call site
            self.get_logger().info("fail-safe mode AGENT: the agent's commands rule")
        else:
            self.get_logger().warning(f"fail-safe mode {out.mode.name}: {out.reason}")
        nan = math.nan
        self.fallback_pub.publish(to_msg(FALLBACK, {
            "stamp_s": now, "mode": float(out.mode),
            "previous_mode": float(previous) if previous is not None else nan,
            "t_backup_c": reading[1] if reading else nan,
            "reading_age_s": now - reading[0] if reading else nan,
            "command_age_s": now - self.command[0] if self.command else nan}))

    def pause_override(self, out: Output) -> Output:
        """The Home Assistant pause switch: relay on, the heater's own thermostat rules."""
        if not self.paused:
            return out
        self.failsafe.u = 1
        return Output(1, Mode.APPLIANCE_THERMOSTAT,
                      "agent paused from Home Assistant: relay on, the appliance thermostat rules")

    def announce(self) -> None:
        """On (re)connect or Home Assistant's start: availability, discovery, subscriptions."""
        config = self.config.home_assistant
        if config is None:
            return
        self.client.publish(ha.bridge_availability(config), ha.ONLINE, qos=1, retain=True)
        try:
            sw_version = version("ewh_control")
        except PackageNotFoundError:
            sw_version = "source checkout"
        for topic, payload in ha.discovery_messages(self.config, sw_version).items():
            self.client.publish(topic, json.dumps(payload), qos=1, retain=True)
        self.ha_sent = {}   # publish every state again
        self.client.subscribe(ha.pause_command_topic(config), qos=1)
        self.client.subscribe(ha.birth_topic(config), qos=1)
        if not self.pause_known:   # the switch's retained state survives a bridge restart
            self.client.subscribe(ha.state_topic(config, "agent_paused"), qos=1)

    def on_home_assistant_message(self, topic: str, payload: bytes) -> bool:
        """Handle the pause switch and Home Assistant's birth message; False for other topics."""
        config = self.config.home_assistant
        if config is None:
            return False
        if topic == ha.birth_topic(config):
            if payload.strip() == b"online":
                self.announce()
            return True
        restore = topic == ha.state_topic(config, "agent_paused")
        if topic != ha.pause_command_topic(config) and not restore:
            return False
        paused = ha.parse_switch(payload)
        if restore:
            self.client.unsubscribe(topic)
            if self.pause_known:
                return True
        if paused is None:
            self.get_logger().warning(f"pause switch: expected ON or OFF on {topic}, got {payload[:40]!r}")
            return True
        self.pause_known = True
        if paused != self.paused:
            self.paused = paused
            self.get_logger().warning("agent paused from Home Assistant: the heater's thermostat rules"
                                      if paused else "agent resumed from Home Assistant")
        return True

    def publish_home_assistant(self, now: float, out: Output) -> None:
        """Publish each entity's state that changed (retained), and the agent's availability."""
        config = self.config.home_assistant
        if config is None or not self.connected:
            return
        agent_online = (self.command is not None
                        and now - self.command[0] <= self.failsafe.params.command_timeout_s)
        latest = {key: self.latest[name][1] for key, name in
                  (("t_backup", "t_backup"), ("t_top", "t_top"), ("element_power", "power"))
                  if name in self.latest}
        command = self.agent_command if agent_online else None
        tariff = self.tariff or {}
        values = {**latest, "relay_command": out.u,
                  "agent_command": command["u"] if command else None,
                  "command_reason": ha.command_reason(self.paused, out.mode, out.u, command),
                  "failsafe_mode": out.mode.name.lower(),
                  "month_peak": tariff.get("month_peak_kw"), "mmp": tariff.get("mmp_kw"),
                  "bill": tariff.get("bill_eur"), "agent_paused": self.paused}
        topics = {ha.agent_availability(config): ha.ONLINE if agent_online else ha.OFFLINE}
        for entity in ha.entities(self.config):
            if entity.key in values:
                payload = ha.state_payload(entity, values[entity.key])
                if payload is not None:
                    topics[ha.state_topic(config, entity.key)] = payload
        for topic, payload in topics.items():
            if self.ha_sent.get(topic) != payload:
                self.client.publish(topic, payload, qos=1, retain=True)
                self.ha_sent[topic] = payload

    def destroy_node(self) -> None:
        if self.config.home_assistant is not None and self.connected:
            # a clean disconnect sends no last will: say it here
            self.client.publish(ha.bridge_availability(self.config.home_assistant), ha.OFFLINE,
                                qos=1, retain=True).wait_for_publish(timeout=2.0)
        self.client.disconnect()
        self.client.loop_stop()
        super().destroy_node()


def main(args=None) -> None:
    run(MqttBridgeNode, args)


if __name__ == "__main__":
    main()
