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

Online learning (`controller:=ppo` with `learn_online:=true`, ewh_control.learning.online) needs each
step's mean element power P_EWH for its reward (Eq. 4); the node hands it to the controller's
`observe_power` before the next decision:
- sim: from /ewh/power. The plant publishes step k's power before the state of step k+1, but two
  topics keep no order between them, so a joined step k+1 waits for the power of step k (the one
  step the learner awaits). Should the plant ask for step k+1 again meanwhile, the agent decides
  without it (the learner then takes u_prev x rated_power_w).
- wall: the time-weighted mean, over the period just ended, of the bridge's heater records: the
  measured element power, or the reported relay state x rated_power_w when the bridge has no power
  reading (online.PeriodPower); with neither covering half the period, u_prev x rated_power_w.
A learning agent in sim mode skips a step whose successor's state has already arrived: it ran
without the agent (the plant's backup decided it, e.g. during a restart), so it is not learned.

With `state_file` set, the agent's state (u_prev, the last command, and the arrays a controller
exposes through `state_arrays()` / `load_state_arrays()`, e.g. the whole online learner) is saved
atomically after every `state_every_steps`-th decision, before its command goes out (so a command
on the wire is on disk too), and restored at start-up; a file that is damaged or does not fit the
controller stops the node at start-up naming the file. In sim mode a restarted agent skips the
steps it already decided and answers a re-sent state with its saved command.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from ewh_control.control.decision import Observation, decide
from ewh_control.controllers import controller_class
from ewh_control.hardware import state_store
from ewh_sim.comfort import ComfortBand
from msg_schemas.contract import EWH_COMMAND, EWH_POWER, EWH_STATE, HOUSEHOLD
from msg_schemas.convert import to_msg
from msg_schemas.hardware import HEATER, live
from msg_schemas.lockstep import StepJoin
from msg_schemas.rosnode import dataclass_from_params, declare, record_publisher, record_subscription, run
from msg_schemas.wallclock import check_period, period_start

_CONTROLLER_PREFIX = "controller/"


class AgentNode(Node):
    def __init__(self, **kwargs):
        super().__init__("ewh_agent", **kwargs)
        self.band = dataclass_from_params(self, ComfortBand)
        self.controller = dataclass_from_params(self, controller_class(declare(self, "controller", "hc")))
        self.learns = bool(getattr(self.controller, "learn_online", False))
        clock_mode = declare(self, "clock_mode", "sim")
        self.state_file = declare(self, "state_file", "")
        self.state_every_steps = declare(self, "state_every_steps", 1)
        if self.state_every_steps < 1:
            raise ValueError(f"parameter state_every_steps must be >= 1, got {self.state_every_steps}")
        self.u_prev = 0
        self.last_command = None
        self.decisions = 0
        self.state_lock = None
        if self.state_file:
            try:
                self.state_lock = state_store.lock(self.state_file)
            except state_store.StateFileError as err:
                raise ValueError(f"parameter state_file: {err}") from None
            self.restore()
        if clock_mode == "sim":
            self.command_pub = record_publisher(self, EWH_COMMAND)
            self.join = StepJoin("state", "household")
            if self.last_command is not None:  # restarted: the steps up to the saved one are done
                self.join.last_stamp_s = self.last_command.data[0]
            self.ready: Observation | None = None  # a joined step waiting for the last one's power
            self.latest_state_s = -math.inf
            self.state_sub = record_subscription(self, EWH_STATE, self.on_state)
            self.household_sub = record_subscription(self, HOUSEHOLD, self.on_household)
            if self.learns:
                self.power_sub = record_subscription(self, EWH_POWER, self.on_power)
        elif clock_mode == "wall":
            self.period_s = declare(self, "period_s", 900.0)
            self.stale_s = declare(self, "stale_s", 300.0)
            # the ppo controller declares `timezone` too: one local clock for both
            timezone = (self.get_parameter("timezone").value if self.has_parameter("timezone")
                        else declare(self, "timezone", "Europe/Brussels"))
            self.tz = check_period(self.period_s, timezone)
            if not self.stale_s > 0:
                raise ValueError(f"parameter stale_s must be > 0, got {self.stale_s}")
            self.latest: dict[str, dict] = {}
            if self.learns:
                from ewh_control.learning.online import PeriodPower

                self.heater_power = PeriodPower(self.stale_s, 2 * self.period_s + self.stale_s,
                                                self.controller.rated_power_w)
            self.command_pub = record_publisher(self, live(EWH_COMMAND))
            self.state_sub = record_subscription(self, live(EWH_STATE), self.on_latest("state"))
            self.household_sub = record_subscription(self, live(HOUSEHOLD), self.on_latest("household"))
            self.heater_sub = record_subscription(self, HEATER, self.on_heater)
            self.next_s = period_start(time.time(), self.period_s, self.tz) + self.period_s
            self.timer = self.create_timer(min(self.period_s / 20.0, 0.5), self.on_tick,
                                           clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            raise ValueError(f"parameter clock_mode must be 'sim' or 'wall', got {clock_mode!r}")

    # --- simulated time: lockstep ---

    def on_state(self, values: dict) -> None:
        stamp = values["stamp_s"]
        if self.last_command is not None and stamp == self.last_command.data[0]:
            self.command_pub.publish(self.last_command)
            return
        if self.ready is not None and stamp == self.ready.stamp_s:
            self.try_act(wait_for_power=False)  # asked again: that power is not coming in time
            return
        self.latest_state_s = max(self.latest_state_s, stamp)
        self.on_record("state", values)

    def on_household(self, values: dict) -> None:
        self.on_record("household", values)

    def on_power(self, values: dict) -> None:
        self.controller.observe_power(values["stamp_s"], values["p_ewh_w"])
        self.try_act()

    def on_record(self, stream: str, values: dict) -> None:
        step = self.join.add(stream, values)
        if step is None:
            return
        if self.ready is not None:
            self.skipped(self.ready.stamp_s)
        self.ready = Observation.from_records(step["state"], step["household"], self.u_prev)
        self.try_act()

    def try_act(self, wait_for_power: bool = True) -> None:
        """Decide the joined step, unless it already ran or the learner awaits the last power."""
        obs = self.ready
        if obs is None:
            return
        if self.learns and obs.stamp_s < self.latest_state_s:
            self.ready = None
            self.skipped(obs.stamp_s)
            return
        if wait_for_power and getattr(self.controller, "awaiting_power_s", None) is not None:
            return
        self.ready = None
        self.act(obs)

    def skipped(self, stamp_s: float) -> None:
        self.get_logger().warning(f"stamp {stamp_s:.0f}: the plant ran this step without this "
                                  "agent: not decided, not learned")

    # --- wall-clock time: latest values at period boundaries ---

    def on_latest(self, name: str):
        return lambda values: self.latest.__setitem__(name, values)

    def on_heater(self, values: dict) -> None:
        self.latest["heater"] = values
        if self.learns:
            self.heater_power.add(values["stamp_s"], values["p_ewh_w"], values["relay_on"])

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
        waiting = getattr(self.controller, "awaiting_power_s", None)
        if waiting is not None:  # the period just ended, as the learner's reward needs it
            self.controller.observe_power(waiting, self.heater_power.mean_w(
                waiting, min(waiting + self.period_s, stamp)))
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
        command = {"stamp_s": obs.stamp_s, "u": decision.u, "u_policy": decision.u_policy,
                   "fallback": float(decision.fallback)}
        self.last_command = to_msg(EWH_COMMAND, command)
        self.decisions += 1
        if self.state_file and self.decisions % self.state_every_steps == 0:
            self.save(command)
        self.command_pub.publish(self.last_command)

    def save(self, command: dict) -> None:
        arrays = {"u_prev": np.array(self.u_prev, dtype=np.int8)}
        exposed = getattr(self.controller, "state_arrays", None)
        if exposed is not None:
            arrays.update({_CONTROLLER_PREFIX + k: v for k, v in exposed().items()})
        meta = {"controller": self.controller.name, "stamp_s": command["stamp_s"], "command": command}
        try:
            state_store.save(self.state_file, arrays, meta)
        except OSError as err:  # keep controlling; the next decision tries again
            self.get_logger().error(f"cannot save state file {self.state_file}: {err}")

    def restore(self) -> None:
        if not Path(self.state_file).exists():
            self.get_logger().info(f"no state file {self.state_file} yet: starting fresh")
            return
        fix = "; move the file away to start fresh"
        try:
            arrays, meta = state_store.load(self.state_file)
            self.u_prev = int(arrays["u_prev"])
            command = meta.get("command")
            self.last_command = to_msg(EWH_COMMAND, command) if command is not None else None
        except (state_store.StateFileError, KeyError, ValueError) as err:
            raise ValueError(f"parameter state_file: {err}{fix}") from None
        exposed = {k[len(_CONTROLLER_PREFIX):]: v for k, v in arrays.items() if k.startswith(_CONTROLLER_PREFIX)}
        if exposed and meta.get("controller") == self.controller.name:
            try:
                self.controller.load_state_arrays(exposed)
            except ValueError as err:
                raise ValueError(f"parameter state_file: {self.state_file}: {err}{fix}") from None
        elif exposed:
            self.get_logger().warning(f"state file {self.state_file} holds {meta.get('controller')!r} "
                                      f"state, not {self.controller.name!r}'s: only u_prev restored")
        elif self.learns:
            self.get_logger().info(f"state file {self.state_file} holds no learner state: online "
                                   "learning starts from the checkpoint")
        self.get_logger().info(f"restored u_prev={self.u_prev} from {self.state_file} "
                               f"(saved at stamp {meta.get('stamp_s')})")


    def destroy_node(self) -> None:
        if self.state_lock is not None:
            self.state_lock.release()
        super().destroy_node()


def main(args=None) -> None:
    run(AgentNode, args)


if __name__ == "__main__":
    main()
