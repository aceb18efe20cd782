"""Agent node: the controller chosen by the `controller` parameter, guarded by the backup (Eq. 10).

ROS wiring only; the decisions are ewh_control.agent.core's (its docstring tells the rules).
`clock_mode: sim` (default) joins /ewh/state and /household/inputs per stamp in lockstep with the
plant (and /ewh/power for an online learner); `clock_mode: wall` (a real heater) decides at each
local `period_s` boundary (quarter hours of `timezone`) on the latest live /ewh/state,
/household/inputs and the bridge's heater record, with no /clock. With `state_file` set the
agent's state is saved every `state_every_steps`-th decision and restored at start-up.
"""

from __future__ import annotations

import time

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from ewh_control.agent.core import AgentCore, LockstepAgent, PeriodAgent
from ewh_control.agent.registry import controller_class, plant_fields
from ewh_sim.comfort import ComfortBand
from ewh_sim.tank import TankParams
from msg_schemas.contract import EWH_COMMAND, EWH_POWER, EWH_STATE, HOUSEHOLD
from msg_schemas.convert import to_cdr
from msg_schemas.hardware import HEATER, live
from msg_schemas.rosnode import dataclass_from_params, declare, record_publisher, record_subscription, run
from msg_schemas.wallclock import check_period


class AgentNode(Node):
    def __init__(self, **kwargs):
        super().__init__("ewh_agent", **kwargs)
        band = dataclass_from_params(self, ComfortBand)
        cls = controller_class(declare(self, "controller", "hc", "hc, rbc, ppo or mpc"))
        # a planning controller (mpc) plans for this node's band and the heater's TankParams,
        # declared here under the plant's names (set both at once under /** in a params file)
        tank = dataclass_from_params(self, TankParams) if "tank" in plant_fields(cls, tank=TankParams()) else None
        self.controller = dataclass_from_params(self, cls, **plant_fields(cls, band, tank))
        clock_mode = declare(self, "clock_mode", "sim", "sim: lockstep on /clock; wall: real time "
                             "(a real heater), decide each local period")
        state_file = declare(self, "state_file", "", "file keeping the agent's state across restarts "
                             "(empty: none)")
        every = declare(self, "state_every_steps", 1, "save the state every N-th decision", at_least=1)
        self.core = AgentCore(self.controller, band, self.get_logger(), state_file, every)
        if clock_mode == "sim":
            self._wire_lockstep()
        elif clock_mode == "wall":
            self._wire_wall_clock()
        else:
            raise ValueError(f"parameter clock_mode must be 'sim' or 'wall', got {clock_mode!r}")

    def _wire_lockstep(self) -> None:
        self.agent = agent = LockstepAgent(self.core)
        self.command_pub = record_publisher(self, EWH_COMMAND)
        self.state_sub = record_subscription(self, EWH_STATE, lambda v: self.publish(agent.on_state(v)))
        self.household_sub = record_subscription(self, HOUSEHOLD,
                                                 lambda v: self.publish(agent.on_household(v)))
        if self.core.learns:
            self.power_sub = record_subscription(self, EWH_POWER, lambda v: self.publish(agent.on_power(v)))

    def _wire_wall_clock(self) -> None:
        period_s = declare(self, "period_s", 900.0, "wall mode: decision period (s)")
        stale_s = declare(self, "stale_s", 300.0, "wall mode: a state older than this (s) is missing")
        # the ppo controller declares `timezone` too: one local clock for both
        timezone = (self.get_parameter("timezone").value if self.has_parameter("timezone")
                    else declare(self, "timezone", "Europe/Brussels", "local clock of the periods"))
        self.agent = agent = PeriodAgent(self.core, period_s, stale_s, check_period(period_s, timezone),
                                         time.time())
        self.command_pub = record_publisher(self, live(EWH_COMMAND))
        self.state_sub = record_subscription(self, live(EWH_STATE), lambda v: agent.on_record("state", v))
        self.household_sub = record_subscription(self, live(HOUSEHOLD),
                                                 lambda v: agent.on_record("household", v))
        self.heater_sub = record_subscription(self, HEATER, lambda v: agent.on_record("heater", v))
        self.timer = self.create_timer(min(period_s / 20.0, 0.5), lambda: self.publish(agent.tick(time.time())),
                                       clock=Clock(clock_type=ClockType.STEADY_TIME))

    def publish(self, commands: list[dict]) -> None:
        for command in commands:
            self.command_pub.publish(to_cdr(EWH_COMMAND, command))

    def destroy_node(self) -> None:
        self.core.close()
        super().destroy_node()


def main(args=None) -> None:
    run(AgentNode, args)


if __name__ == "__main__":
    main()
