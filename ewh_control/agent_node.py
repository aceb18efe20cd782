"""Agent node: the controller chosen by the `controller` parameter, guarded by the backup (Eq. 10).

Each step it joins the tank state and household inputs of one stamp, makes one `decide` call and
publishes the command. A re-sent state (the plant asking again) gets the same command again.
"""

from __future__ import annotations

from rclpy.node import Node

from ewh_control.controllers import ComfortBand, Observation, controller_class, decide
from msg_schemas.contract import EWH_COMMAND, EWH_STATE, HOUSEHOLD
from msg_schemas.convert import to_msg
from msg_schemas.lockstep import StepJoin
from msg_schemas.rosnode import (dataclass_from_params, declare, record_publisher,
                                 record_subscription, run)


class AgentNode(Node):
    def __init__(self, **kwargs):
        super().__init__("ewh_agent", **kwargs)
        self.band = dataclass_from_params(self, ComfortBand)
        self.controller = dataclass_from_params(self, controller_class(declare(self, "controller", "hc")))
        self.command_pub = record_publisher(self, EWH_COMMAND)
        self.join = StepJoin("state", "household")
        self.state_sub = record_subscription(self, EWH_STATE, self.on_state)
        self.household_sub = record_subscription(self, HOUSEHOLD, self.on_household)
        self.u_prev = 0
        self.last_command = None

    def on_state(self, values: dict) -> None:
        if self.last_command is not None and values["stamp_s"] == self.last_command.data[0]:
            self.command_pub.publish(self.last_command)
            return
        self.on_record("state", values)

    def on_household(self, values: dict) -> None:
        self.on_record("household", values)

    def on_record(self, stream: str, values: dict) -> None:
        step = self.join.add(stream, values)
        if step is None:
            return
        obs = Observation.from_records(step["state"], step["household"], self.u_prev)
        decision = decide(self.controller, obs, self.band)
        if decision.fallback:
            self.get_logger().warning(f"stamp {obs.stamp_s:.0f}: {decision.reason}")
        self.u_prev = decision.u
        self.last_command = to_msg(EWH_COMMAND, {"stamp_s": obs.stamp_s, "u": decision.u,
                                                 "u_policy": decision.u_policy,
                                                 "fallback": float(decision.fallback)})
        self.command_pub.publish(self.last_command)


def main(args=None) -> None:
    run(AgentNode, args)


if __name__ == "__main__":
    main()
