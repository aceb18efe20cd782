"""MQTT bridge node: the real heater's relay and sensors on one side, the ROS topics on the other.

In: the device's temperature(s), relay state and element power over MQTT (topics, payloads and
units from the YAML file of the `config` parameter, see ewh_control.hardware.bridge_config). Out on ROS:
/ewh/state (each temperature as it arrives, stamped with the wall time), the heater record, and a
fallback event at each fail-safe mode change. In from ROS: the agent's /ewh/command. Out on MQTT:
the relay command that ewh_control.hardware.failsafe decides every `tick_s`, sent when its
`RelayLink` says so (a change, every `republish_s`, after a reconnect, on a relay mismatch).
The decisions are ewh_control.hardware.bridge_core's; this node is the ROS and MQTT wiring.
paho's network thread reconnects with exponential back-off (`reconnect_min_s` doubling up to
`reconnect_max_s`); its callbacks only queue what arrived, and the ROS timer does all the work,
so there is a single thread of control.

While the broker is unreachable no command can reach the relay: the device keeps its last state
(see docs/connect-your-heater.md for the device-side guard); the bridge logs the loss, and on
reconnect re-sends the command and asks the device for fresh readings at once.

It needs paho-mqtt >= 2 (ewh_control.hardware.mqtt_client): with an older one it stops at once
with one line saying so, exit status 2.
"""

from __future__ import annotations

import queue
import sys
import time

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from ewh_control.hardware.bridge_config import BridgeConfigError, load_config
from ewh_control.hardware.bridge_core import BridgeCore, package_version
from ewh_control.hardware.failsafe import Failsafe, FailsafeParams
from ewh_control.hardware.mqtt_client import mqtt_client, paho_problem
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


class MqttBridgeNode(Node):
    def __init__(self, **kwargs):
        super().__init__("ewh_mqtt_bridge", **kwargs)
        path = declare(self, "config", "", "bridge YAML file: broker, MQTT topics, payloads, units")
        failsafe = Failsafe(dataclass_from_params(self, ComfortBand), dataclass_from_params(self, FailsafeParams))
        tick_s = declare(self, "tick_s", 0.5, "fail-safe check period (s)")
        parameters_declared(self)
        if not path:
            raise ValueError("parameter config: name the bridge YAML file "
                             "(e.g. ewh_control/hardware/config/shelly_plus_1pm.yaml)")
        try:
            config = load_config(path)
        except BridgeConfigError as err:
            raise ValueError(f"parameter config: {err}") from None
        if not tick_s > 0:
            raise ValueError(f"parameter tick_s must be > 0, got {tick_s}")
        self.core = BridgeCore(config, failsafe, package_version())

        self.pubs = {kind: (record, record_publisher(self, record))
                     for kind, record in (("state", live(EWH_STATE)), ("heater", HEATER), ("fallback", FALLBACK))}
        self.command_sub = record_subscription(self, live(EWH_COMMAND), self.core.on_command)
        if config.home_assistant is not None:
            self.tariff_sub = record_subscription(self, live(TARIFF), self.core.on_tariff)
        self.events: queue.SimpleQueue = queue.SimpleQueue()
        self.client = mqtt_client(config.broker, config.broker.client_id, lambda *event: self.events.put(event))
        will = self.core.last_will()
        if will is not None:
            self.client.will_set(will.topic, will.payload, qos=will.qos, retain=will.retain)
        self.client.connect_async(config.broker.host, config.broker.port, config.broker.keepalive_s)
        self.client.loop_start()
        self.timer = self.create_timer(tick_s, self.on_tick, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def on_tick(self) -> None:
        """What paho queued since the last tick, then the tick's relay decision."""
        while True:
            try:
                kind, *args = self.events.get_nowait()
            except queue.Empty:
                break
            if kind == "connect":
                self.send(self.core.on_connect(str(args[0]) if args[0].is_failure else None, time.monotonic()))
            elif kind == "disconnect":
                self.send(self.core.on_disconnect(str(args[0])))
            else:
                self.send(self.core.on_message(*args, time.time()))
        self.send(self.core.tick(time.time(), time.monotonic()))

    def send(self, actions) -> None:
        for kind, payload in actions:
            if kind == "mqtt":
                self.client.publish(payload.topic, payload.payload, qos=payload.qos, retain=payload.retain)
            elif kind == "subscribe":
                self.client.subscribe(payload, qos=1)
            elif kind == "unsubscribe":
                self.client.unsubscribe(payload)
            elif kind in self.pubs:
                record, pub = self.pubs[kind]
                pub.publish(to_msg(record, payload))
            elif kind == "info":   # rclpy wants one severity per call site
                self.get_logger().info(payload)
            elif kind == "warning":
                self.get_logger().warning(payload)
            else:
                self.get_logger().error(payload)

    def destroy_node(self) -> None:
        for p in self.core.stopping():   # a clean disconnect sends no last will: say it here
            self.client.publish(p.topic, p.payload, qos=p.qos, retain=p.retain).wait_for_publish(timeout=2.0)
        self.client.disconnect()
        self.client.loop_stop()
        super().destroy_node()


def main(args=None) -> None:
    problem = paho_problem()
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        sys.exit(2)
    run(MqttBridgeNode, args)


if __name__ == "__main__":
    main()
