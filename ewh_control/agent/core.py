"""The agent's decisions, without ROS: one core and the two ways time reaches it.

`AgentCore` makes one `decide` call per step (the controller behind the backup H, Eq. 10) and
keeps what a restart needs: u_prev, the last command and the arrays a controller exposes through
`state_arrays()` / `load_state_arrays()` (e.g. the whole online learner). With a `state_file` it
saves that atomically after every `state_every_steps`-th decision, before the command goes out
(so a command on the wire is on disk too), and restores it at start-up; a file that is damaged or
does not fit the controller is a ValueError naming the file.

Two clocks drive the core; each takes record dicts and returns the command dicts to publish:
- `LockstepAgent` (simulated time): joins the tank state and household inputs of one stamp and
  decides once per stamp. A re-sent state (the plant asking again) gets the same command again;
  a restarted agent skips the steps it already decided. A learning controller (online PPO) needs
  each step's mean element power P_EWH for its reward (Eq. 4) before the next decision: the plant
  publishes step k's power before the state of step k+1, but two topics keep no order between
  them, so a joined step k+1 waits for the power of step k. Should the plant ask for step k+1
  again meanwhile, the agent decides without it (the learner then takes u_prev x rated_power_w).
  A learning agent skips a step whose successor's state has already arrived: it ran without the
  agent (the plant's backup decided it, e.g. during a restart), so it is not learned.
- `PeriodAgent` (a real heater, wall time): decides at each boundary of the local `period_s`
  periods on the latest state and household inputs; a temperature older than `stale_s` counts as
  missing, so `decide` takes its safe action, and missing household inputs are NaN. u_prev is the
  relay state the bridge last applied (its fail-safe may have switched within the period, e.g.
  Eq. 10 at T_max), else the agent's own last command. A learner gets the time-weighted mean
  element power of the period just ended (online.PeriodPower).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ewh_control.agent import state_store
from ewh_control.control.decision import Observation, decide
from ewh_sim.comfort import ComfortBand
from msg_schemas.contract import EWH_COMMAND
from msg_schemas.lockstep import StepJoin
from msg_schemas.wallclock import period_start

CONTROLLER_PREFIX = "controller/"
_FIX = "; move the file away to start fresh"


class AgentCore:
    """One decision per call, and the state file; `log` has info/warning/error (a node's logger)."""

    def __init__(self, controller, band: ComfortBand, log, state_file: str = "",
                 state_every_steps: int = 1):
        if state_every_steps < 1:
            raise ValueError(f"parameter state_every_steps must be >= 1, got {state_every_steps}")
        self.controller, self.band, self.log = controller, band, log
        self.state_file, self.state_every_steps = state_file, state_every_steps
        self.learns = bool(getattr(controller, "learn_online", False))
        self.u_prev = 0
        self.last_command: dict | None = None
        self.decisions = 0
        self.state_lock = None
        if state_file:
            try:  # one agent per state file: a second one would race the first
                self.state_lock = state_store.lock(state_file)
            except state_store.StateFileError as err:
                raise ValueError(f"parameter state_file: {err}") from None
            try:
                self._restore()
            except BaseException:
                self.close()  # a refused file leaves it free for the next try
                raise

    def close(self) -> None:
        """Release the state file for the next agent."""
        if self.state_lock is not None:
            self.state_lock.release()
            self.state_lock = None

    def act(self, obs: Observation) -> dict:
        """The command record of one step (saved first when a state file is due)."""
        decision = decide(self.controller, obs, self.band)
        if decision.fallback:
            self.log.warning(f"stamp {obs.stamp_s:.0f}: {decision.reason}")
        self.u_prev = decision.u
        command = {"stamp_s": obs.stamp_s, "u": decision.u, "u_policy": decision.u_policy,
                   "fallback": float(decision.fallback)}
        self.last_command = command
        self.decisions += 1
        if self.state_file and self.decisions % self.state_every_steps == 0:
            self._save(command)
        return command

    def _save(self, command: dict) -> None:
        arrays = {"u_prev": np.array(self.u_prev, dtype=np.int8)}
        exposed = getattr(self.controller, "state_arrays", None)
        if exposed is not None:
            arrays.update({CONTROLLER_PREFIX + k: v for k, v in exposed().items()})
        meta = {"controller": self.controller.name, "stamp_s": command["stamp_s"], "command": command}
        try:
            state_store.save(self.state_file, arrays, meta)
        except OSError as err:  # keep controlling; the next decision tries again
            self.log.error(f"cannot save state file {self.state_file}: {err}")

    def _restore(self) -> None:
        if not Path(self.state_file).exists():
            self.log.info(f"no state file {self.state_file} yet: starting fresh")
            return
        try:
            arrays, meta = state_store.load(self.state_file)
            self.u_prev = int(arrays["u_prev"])
            command = meta.get("command")
            self.last_command = ({f: float(command[f]) for f in EWH_COMMAND.fields}
                                 if command is not None else None)
        except (state_store.StateFileError, KeyError, TypeError, ValueError) as err:
            raise ValueError(f"parameter state_file: {err}{_FIX}") from None
        exposed = {k[len(CONTROLLER_PREFIX):]: v for k, v in arrays.items() if k.startswith(CONTROLLER_PREFIX)}
        if exposed and meta.get("controller") == self.controller.name:
            try:
                self.controller.load_state_arrays(exposed)
            except ValueError as err:
                raise ValueError(f"parameter state_file: {self.state_file}: {err}{_FIX}") from None
        elif exposed:
            self.log.warning(f"state file {self.state_file} holds {meta.get('controller')!r} "
                             f"state, not {self.controller.name!r}'s: only u_prev restored")
        elif self.learns:
            self.log.info(f"state file {self.state_file} holds no learner state: online "
                          "learning starts from the checkpoint")
        self.log.info(f"restored u_prev={self.u_prev} from {self.state_file} "
                      f"(saved at stamp {meta.get('stamp_s')})")


class LockstepAgent:
    """Simulated time: one decision per stamp once its state and inputs (and, for a learner, the
    last step's power) are in; see the module docstring."""

    def __init__(self, core: AgentCore):
        self.core = core
        self.join = StepJoin("state", "household")
        if core.last_command is not None:  # restarted: the steps up to the saved one are done
            self.join.last_stamp_s = core.last_command["stamp_s"]
        self.ready: Observation | None = None  # a joined step waiting for the last one's power
        self.latest_state_s = -math.inf

    def on_state(self, values: dict) -> list[dict]:
        stamp = values["stamp_s"]
        last = self.core.last_command
        if last is not None and stamp == last["stamp_s"]:
            return [last]
        if self.ready is not None and stamp == self.ready.stamp_s:
            return self._try_act(wait_for_power=False)  # asked again: that power is not coming in time
        self.latest_state_s = max(self.latest_state_s, stamp)
        return self._on_record("state", values)

    def on_household(self, values: dict) -> list[dict]:
        return self._on_record("household", values)

    def on_power(self, values: dict) -> list[dict]:
        self.core.controller.observe_power(values["stamp_s"], values["p_ewh_w"])
        return self._try_act()

    def _on_record(self, stream: str, values: dict) -> list[dict]:
        step = self.join.add(stream, values)
        if step is None:
            return []
        if self.ready is not None:
            self._skipped(self.ready.stamp_s)
        self.ready = Observation.from_records(step["state"], step["household"], self.core.u_prev)
        return self._try_act()

    def _try_act(self, wait_for_power: bool = True) -> list[dict]:
        """Decide the joined step, unless it already ran or the learner awaits the last power."""
        obs = self.ready
        if obs is None:
            return []
        if self.core.learns and obs.stamp_s < self.latest_state_s:
            self.ready = None
            self._skipped(obs.stamp_s)
            return []
        if wait_for_power and getattr(self.core.controller, "awaiting_power_s", None) is not None:
            return []
        self.ready = None
        return [self.core.act(obs)]

    def _skipped(self, stamp_s: float) -> None:
        self.core.log.warning(f"stamp {stamp_s:.0f}: the plant ran this step without this "
                              "agent: not decided, not learned")


class PeriodAgent:
    """Wall time: one decision at each local period boundary on the latest fresh records."""

    def __init__(self, core: AgentCore, period_s: float, stale_s: float, tz, now_s: float):
        if not stale_s > 0:
            raise ValueError(f"parameter stale_s must be > 0, got {stale_s}")
        self.core, self.period_s, self.stale_s, self.tz = core, period_s, stale_s, tz
        self.latest: dict[str, dict] = {}
        self.heater_power = None
        if core.learns:
            from ewh_control.learning.online import PeriodPower

            self.heater_power = PeriodPower(stale_s, 2 * period_s + stale_s, core.controller.rated_power_w)
        self.next_s = period_start(now_s, period_s, tz) + period_s

    def on_record(self, name: str, values: dict) -> None:
        """The latest "state", "household" or "heater" record."""
        self.latest[name] = values
        if name == "heater" and self.heater_power is not None:
            self.heater_power.add(values["stamp_s"], values["p_ewh_w"], values["relay_on"])

    def tick(self, now_s: float) -> list[dict]:
        if now_s < self.next_s:
            return []
        stamp = period_start(now_s, self.period_s, self.tz)
        self.next_s = stamp + self.period_s
        state = self._fresh("state", now_s) or {"t_backup_c": math.nan, "t_mean_c": math.nan}
        household = self._fresh("household", now_s) or {"pv_w": math.nan, "load_w": math.nan}
        heater = self._fresh("heater", now_s)
        if heater is not None and math.isfinite(heater["u"]):
            self.core.u_prev = int(heater["u"])
        controller = self.core.controller
        waiting = getattr(controller, "awaiting_power_s", None)
        if waiting is not None:  # the period just ended, as the learner's reward needs it
            controller.observe_power(waiting, self.heater_power.mean_w(
                waiting, min(waiting + self.period_s, stamp)))
        obs = Observation.from_records({**state, "stamp_s": stamp}, household, self.core.u_prev)
        return [self.core.act(obs)]

    def _fresh(self, name: str, now_s: float) -> dict | None:
        values = self.latest.get(name)
        if values is None or now_s - values["stamp_s"] > self.stale_s:
            return None
        return values
