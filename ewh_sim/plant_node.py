"""Plant simulator node: the heater, and the master of simulated time (ROS wiring only).

The lockstep (when a step runs, what happens when a peer is slow or gone, who decides a step) is
ewh_sim.plant_loop.PlantLoop; this node feeds it records, wall-clock ticks and looks at the ROS
graph, and publishes what it returns. It also reads /clock, so that another plant's ticks, with
the time their publisher wrote them, tell the loop which simulation was stepping first (taken
at each watchdog tick from a hidden node that no executor spins: rclpy's EventsExecutor cannot
hand a callback the message info).
When the loop stops the run (a peer gone, another simulation on the domain) the node exits with
status 1 after logging why.
"""

from __future__ import annotations

import sys
import time

from rclpy.clock import Clock as WallClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from ewh_sim.comfort import ComfortBand
from ewh_sim.household import default_house
from ewh_sim.plant import Plant
from ewh_sim.plant_loop import GRAPH_TOPICS, Peers, PlantLoop
from ewh_sim.tank import TankParams
from msg_schemas.contract import EWH_COMMAND, EWH_POWER, EWH_STATE, HOUSEHOLD
from msg_schemas.convert import clock_cdr, to_cdr
from msg_schemas.rosnode import (
    PolledRecords,
    clock_publisher,
    clock_subscription,
    dataclass_from_params,
    declare,
    record_publisher,
    record_subscription,
    resolved,
    run,
)

WATCHDOG_PERIOD_S = 0.02


class PlantNode(Node):
    def __init__(self, **kwargs):
        super().__init__("ewh_plant", **kwargs)
        tank = dataclass_from_params(self, TankParams)
        band = dataclass_from_params(self, ComfortBand)
        self.loop = PlantLoop(
            Plant(tank, t_init_c=declare(self, "t_init_c", 50.0, "tank temperature at the start (C)")), band,
            start_s=declare(self, "start_s", default_house(days=1).start_s, "UTC epoch seconds of the first step"),
            n_steps=declare(self, "n_steps", 96, "steps to simulate, then stop", at_least=1),
            timeout_s=declare(self, "timeout_s", 1.0,
                              "wall seconds between looks at the ROS graph while a step waits for a peer"),
            max_retries=declare(self, "max_retries", -1,
                                "-1: never publish a step again; N >= 0: again up to N times, then the "
                                "backup H decides", at_least=-1),
            min_power_subscribers=declare(self, "min_power_subscribers", 1,
                                          "subscribers of ewh/power to wait for before the first step",
                                          at_least=0))
        self.clock_pub = clock_publisher(self)
        self.first_tick_ns: int | None = None  # wall time (epoch ns) this plant wrote its first tick
        self.clock_reader = Node("_ewh_plant_clock_reader", namespace=self.get_namespace(),
                                 context=self.context)
        self.clock_sub = clock_subscription(self.clock_reader, lambda stamp_s: None)
        self.pubs = {"state": (EWH_STATE, record_publisher(self, EWH_STATE)),
                     "power": (EWH_POWER, record_publisher(self, EWH_POWER))}
        # the household inputs arrive before the command they lead to: taken when a command
        # comes (and at each watchdog tick), they cost no wake-up of their own
        self.household = PolledRecords(self, None)
        self.household.add(HOUSEHOLD, lambda v, _: self.send(
            self.loop.on_record("household", v, time.monotonic())))
        self.command_sub = record_subscription(self, EWH_COMMAND, self.on_command)
        self.watchdog = self.create_timer(WATCHDOG_PERIOD_S, self.on_watchdog,
                                          clock=WallClock(clock_type=ClockType.STEADY_TIME))

    def peers(self) -> Peers:
        """Counts in this node's namespace: another namespace's loop is no peer."""
        return Peers({t: self.count_publishers(resolved(self, t)) for t in GRAPH_TOPICS},
                     self.count_subscribers(resolved(self, EWH_POWER.topic)))

    def read_clock(self) -> None:
        """Hand the loop every /clock tick received since the last look, with its write time."""
        with self.clock_sub.handle:
            # raw: only its info is read
            while (taken := self.clock_sub.handle.take_message(Clock, True)) is not None:
                self.send(self.loop.on_clock(taken[1]["source_timestamp"], self.first_tick_ns))

    def on_command(self, values: dict) -> None:
        self.household.drain()
        self.send(self.loop.on_record("command", values, time.monotonic()))

    def on_watchdog(self) -> None:
        self.household.drain()
        self.read_clock()
        self.send(self.loop.on_tick(time.monotonic(), self.peers))
        if self.loop.finished or self.loop.failure is not None:
            self.watchdog.cancel()

    def destroy_node(self) -> None:
        self.household.destroy()
        self.clock_reader.destroy_node()
        super().destroy_node()

    def send(self, actions) -> None:
        for kind, payload in actions:
            if kind == "clock":
                if self.first_tick_ns is None:
                    self.first_tick_ns = time.time_ns()
                self.clock_pub.publish(clock_cdr(payload))
            elif kind in self.pubs:
                record, pub = self.pubs[kind]
                pub.publish(to_cdr(record, payload))
            elif kind == "info":  # one call site per severity: rclpy's logger insists
                self.get_logger().info(payload)
            elif kind == "warning":
                self.get_logger().warning(payload)
            else:
                self.get_logger().error(payload)


def main(args=None) -> None:
    if run(PlantNode, args, done=lambda node: node.loop.failure is not None).loop.failure is not None:
        sys.exit(1)


if __name__ == "__main__":
    main()
