"""Plant simulator node: the heater, and the master of simulated time.

Each step it publishes /clock and the tank state at t_k, waits for the household inputs and the
element command of that step, integrates the step and publishes its mean power. A missing input
is asked for again by re-publishing the step (up to `max_retries` times, `timeout_s` of wall time
each); after that the heater's own thermostat, the backup H of Eq. 10, decides and zero draw is
assumed for missing household data, so a lost message never deadlocks the loop.
"""

from __future__ import annotations

import time

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from ewh_sim.comfort import ComfortBand, backup_action
from ewh_sim.household import default_house
from ewh_sim.plant import Plant
from ewh_sim.tank import TankParams
from msg_schemas.contract import EWH_COMMAND, EWH_POWER, EWH_STATE, HOUSEHOLD
from msg_schemas.convert import clock_msg, to_msg
from msg_schemas.lockstep import StepJoin
from msg_schemas.rosnode import (
    clock_publisher,
    dataclass_from_params,
    declare,
    record_publisher,
    record_subscription,
    run,
)

WATCHDOG_PERIOD_S = 0.02


class PlantNode(Node):
    def __init__(self, **kwargs):
        super().__init__("ewh_plant", **kwargs)
        tank = dataclass_from_params(self, TankParams)
        self.band = dataclass_from_params(self, ComfortBand)
        self.plant = Plant(tank, t_init_c=declare(self, "t_init_c", 50.0, "tank temperature at the start (C)"))
        self.start_s = declare(self, "start_s", default_house(days=1).start_s,
                                   "UTC epoch seconds of the first step")
        self.n_steps = declare(self, "n_steps", 96, "steps to simulate, then stop")
        self.timeout_s = declare(self, "timeout_s", 2.0,
                                 "wall seconds to wait for a step's inputs before asking again")
        self.max_retries = declare(self, "max_retries", 3,
                                   "times to ask again before the backup H decides the step")
        self.min_power_subscribers = declare(
            self, "min_power_subscribers", 1, "subscribers of /ewh/power to wait for before the first step")
        if self.n_steps < 1:
            raise ValueError(f"parameter n_steps must be >= 1, got {self.n_steps}")
        if self.timeout_s <= 0:
            raise ValueError(f"parameter timeout_s must be > 0, got {self.timeout_s}")

        self.clock_pub = clock_publisher(self)
        self.state_pub = record_publisher(self, EWH_STATE)
        self.power_pub = record_publisher(self, EWH_POWER)
        self.join = StepJoin("household", "command")
        self.household_sub = record_subscription(self, HOUSEHOLD, self.on_household)
        self.command_sub = record_subscription(self, EWH_COMMAND, self.on_command)
        self.watchdog = self.create_timer(WATCHDOG_PERIOD_S, self.on_watchdog,
                                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.k = 0
        self.started = False
        self.finished = False
        self.pending: dict = {}
        self.u_prev = 0
        self.sent_at = 0.0
        self.retries = 0

    @property
    def stamp_s(self) -> float:
        return self.start_s + self.k * self.plant.tank.params.step_s

    def on_household(self, values: dict) -> None:
        self.on_record("household", values)

    def on_command(self, values: dict) -> None:
        self.on_record("command", values)

    def on_record(self, stream: str, values: dict) -> None:
        if not self.started or self.finished or values["stamp_s"] != self.stamp_s:
            return
        self.pending[stream] = values
        step = self.join.add(stream, values)
        if step is not None:
            self.advance(step["command"]["u"], step["household"]["draw_l"])

    def on_watchdog(self) -> None:
        """Start once the peers are there; re-ask or fall back when a step's inputs are late."""
        if self.finished:
            return
        if not self.started:
            if (self.count_publishers(HOUSEHOLD.topic) and self.count_publishers(EWH_COMMAND.topic)
                    and self.count_subscribers(EWH_POWER.topic) >= self.min_power_subscribers):
                self.started = True
                self.wall_start = time.monotonic()
                self.publish_step()
            return
        if time.monotonic() - self.sent_at < self.timeout_s:
            return
        missing = sorted({"household", "command"} - self.pending.keys())
        if self.retries < self.max_retries:
            self.retries += 1
            self.get_logger().warning(
                f"step {self.k}: no {', '.join(missing)} after {self.timeout_s} s, asking again "
                f"({self.retries}/{self.max_retries})")
            self.publish_step(resend=True)
            return
        state = self.plant.readings(self.stamp_s)
        u = int(self.pending["command"]["u"]) if "command" in self.pending else int(
            backup_action(state["t_backup_c"], self.u_prev, self.band))
        draw = self.pending["household"]["draw_l"] if "household" in self.pending else 0.0
        self.get_logger().error(
            f"step {self.k}: {', '.join(missing)} lost; backup decides u={u}, draw {draw} L")
        self.advance(u, draw)

    def publish_step(self, resend: bool = False) -> None:
        self.clock_pub.publish(clock_msg(self.stamp_s))
        self.state_pub.publish(to_msg(EWH_STATE, self.plant.readings(self.stamp_s)))
        self.sent_at = time.monotonic()
        if not resend:
            self.retries = 0

    def advance(self, u: float, draw_l: float) -> None:
        draw_l, reason = self.plant.admissible_draw_l(draw_l)
        if reason:
            self.get_logger().warning(f"step {self.k}: {reason}")
        self.u_prev = int(u)
        self.power_pub.publish(to_msg(EWH_POWER, self.plant.step(self.stamp_s, self.u_prev, draw_l)))
        self.pending = {}
        self.k += 1
        if self.k < self.n_steps:
            self.publish_step()
            return
        self.finished = True
        self.watchdog.cancel()
        wall = time.monotonic() - self.wall_start
        self.get_logger().info(f"finished {self.n_steps} steps in {wall:.2f} s "
                               f"({self.n_steps / wall:.0f} steps/s)")


def main(args=None) -> None:
    run(PlantNode, args)


if __name__ == "__main__":
    main()
