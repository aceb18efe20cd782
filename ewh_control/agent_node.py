"""Agent node: the controller chosen by the `controller` parameter, guarded by the backup (Eq. 10).

`clock_mode: sim` (default): each step it joins the tank state and household inputs of one stamp,
makes one `decide` call and publishes the command. A re-sent state (the plant asking again) gets
the same command again.

`clock_mode: wall` (a real heater): it decides at each boundary of the local `period_s` periods
(quarter hours of `timezone`) on the latest /ewh/state and /household/inputs; a temperature older
than `stale_s` counts as missing, so `decide` takes its safe action, and missing household inputs
are NaN. No /clock, no lockstep join. u_prev is the relay state the bridge last applied (its
fail-safe may have switched within the period, e.g. Eq. 10 at T_max), else the agent's own last
command.

With `state_file` set, the controller state (u_prev and the arrays a controller exposes through
`state_arrays()` / `load_state_arrays()`) is saved atomically after each decision and restored at
start-up, so a restart continues where the agent stopped.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from ewh_control import state_store
from ewh_control.controllers import ComfortBand, Observation, controller_class, decide
from ewh_control.wallclock import check_period, period_start
from msg_schemas.contract import EWH_COMMAND, EWH_STATE, HOUSEHOLD
from msg_schemas.convert import to_msg
from msg_schemas.hardware import HEATER, live
from msg_schemas.lockstep import StepJoin
from msg_schemas.rosnode import (dataclass_from_params, declare, record_publisher,
                                 record_subscription, run)

_CONTROLLER_PREFIX = "controller/"


class AgentNode(Node):
    def __init__(self, **kwargs):
        super().__init__("ewh_agent", **kwargs)
        self.band = dataclass_from_params(self, ComfortBand)
        self.controller = dataclass_from_params(self, controller_class(declare(self, "controller", "hc")))
        clock_mode = declare(self, "clock_mode", "sim")
        self.state_file = declare(self, "state_file", "")
        self.u_prev = 0
        self.last_command = None
        if self.state_file:
            self.restore()
        if clock_mode == "sim":
            self.command_pub = record_publisher(self, EWH_COMMAND)
            self.join = StepJoin("state", "household")
            self.state_sub = record_subscription(self, EWH_STATE, self.on_state)
            self.household_sub = record_subscription(self, HOUSEHOLD, self.on_household)
        elif clock_mode == "wall":
            self.period_s = declare(self, "period_s", 900.0)
            self.stale_s = declare(self, "stale_s", 300.0)
            self.tz = check_period(self.period_s, declare(self, "timezone", "Europe/Brussels"))
            if not self.stale_s > 0:
                raise ValueError(f"parameter stale_s must be > 0, got {self.stale_s}")
            self.latest: dict[str, dict] = {}
            self.command_pub = record_publisher(self, live(EWH_COMMAND))
            self.state_sub = record_subscription(self, live(EWH_STATE), self.on_latest("state"))
            self.household_sub = record_subscription(self, live(HOUSEHOLD), self.on_latest("household"))
            self.heater_sub = record_subscription(self, HEATER, self.on_latest("heater"))
            self.next_s = period_start(time.time(), self.period_s, self.tz) + self.period_s
            self.timer = self.create_timer(min(self.period_s / 20.0, 0.5), self.on_tick,
                                           clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            raise ValueError(f"parameter clock_mode must be 'sim' or 'wall', got {clock_mode!r}")

    # --- simulated time: lockstep ---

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
        self.act(Observation.from_records(step["state"], step["household"], self.u_prev))

    # --- wall-clock time: latest values at period boundaries ---

    def on_latest(self, name: str):
        return lambda values: self.latest.__setitem__(name, values)

    def on_tick(self) -> None:
        now = time.time()
        if now < self.next_s:
            return
        stamp = period_start(now, self.period_s, self.tz)
        self.next_s = stamp + self.period_s
        state = self.fresh("state", now) or {"t_backup_c": math.nan, "t_mean_c": math.nan}
        household = self.fresh("household", now) or {"pv_w": math.nan, "load_w": math.nan}
        heater = self.fresh("heater", now)
        if heater is not None and math.isfinite(heater["u"]):
            self.u_prev = int(heater["u"])
        self.act(Observation.from_records({**state, "stamp_s": stamp}, household, self.u_prev))

    def fresh(self, name: str, now: float) -> dict | None:
        values = self.latest.get(name)
        if values is None or now - values["stamp_s"] > self.stale_s:
            return None
        return values

    # --- both ---

    def act(self, obs: Observation) -> None:
        decision = decide(self.controller, obs, self.band)
        if decision.fallback:
            self.get_logger().warning(f"stamp {obs.stamp_s:.0f}: {decision.reason}")
        self.u_prev = decision.u
        self.last_command = to_msg(EWH_COMMAND, {"stamp_s": obs.stamp_s, "u": decision.u,
                                                 "u_policy": decision.u_policy,
                                                 "fallback": float(decision.fallback)})
        self.command_pub.publish(self.last_command)
        if self.state_file:
            self.save(obs.stamp_s)

    def save(self, stamp_s: float) -> None:
        arrays = {"u_prev": np.array(self.u_prev, dtype=np.int8)}
        exposed = getattr(self.controller, "state_arrays", None)
        if exposed is not None:
            arrays.update({_CONTROLLER_PREFIX + k: v for k, v in exposed().items()})
        state_store.save(self.state_file, arrays, {"controller": self.controller.name, "stamp_s": stamp_s})

    def restore(self) -> None:
        if not Path(self.state_file).exists():
            self.get_logger().info(f"no state file {self.state_file} yet: starting fresh")
            return
        try:
            arrays, meta = state_store.load(self.state_file)
            self.u_prev = int(arrays["u_prev"])
        except (state_store.StateFileError, KeyError) as err:
            raise ValueError(f"parameter state_file: {err}; move the file away to start fresh") from None
        exposed = {k[len(_CONTROLLER_PREFIX):]: v for k, v in arrays.items() if k.startswith(_CONTROLLER_PREFIX)}
        if exposed and meta.get("controller") == self.controller.name:
            self.controller.load_state_arrays(exposed)
        elif exposed:
            self.get_logger().warning(f"state file {self.state_file} holds {meta.get('controller')!r} "
                                      f"state, not {self.controller.name!r}'s: only u_prev restored")
        self.get_logger().info(f"restored u_prev={self.u_prev} from {self.state_file} "
                               f"(saved at stamp {meta.get('stamp_s')})")


def main(args=None) -> None:
    run(AgentNode, args)


if __name__ == "__main__":
    main()
