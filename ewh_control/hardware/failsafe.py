"""Fail-safe rules of the MQTT bridge, the layer closest to the relay (pure, no ROS, no MQTT).

Each tick the bridge asks `Failsafe.step` which relay state to send, given the latest measured
temperature and the latest agent command with their ages:

1. Fresh, plausible reading: Eq. 10 on it (on at or below T_min, off at or above T_max); in
   between the agent's command while it is fresh (and not the agent's own safe action), else
   local hysteresis (keep the last relay state, which with Eq. 10 is the paper's HC). Eq. 10
   acts on every reading here, not once per period as in simulation: once it overrode a
   command, hysteresis rules until the agent's next command, so the relay does not chatter.
2. Stale reading whose last plausible value was at or above T_max, for at most `hot_hold_s`:
   off. The water was hot when last seen; it needs no heat soon.
3. Anything else (no reading, stale, NaN, outside the plausible range): relay ON and the
   appliance's own thermostat rules. Rationale: without a trusted temperature this layer cannot
   know whether heat is needed, and the appliance thermostat and thermal cut-out are the
   heater's certified protection; relay off would risk cold water indefinitely, relay on only
   costs flexibility (the tariff benefit), never safety.

An optional weekly anti-legionella cycle overrides 1 and the agent: relay on from the configured
local weekday and hour until a fresh reading reaches `legionella_c`, for at most
`legionella_max_h` (the appliance thermostat must be set at or above `legionella_c`). A week in
which the tank already reached `legionella_c` skips the cycle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, timedelta
from enum import IntEnum
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from ewh_sim.comfort import ComfortBand, backup_action

WEEK_S = 7 * 86400.0


class Mode(IntEnum):
    """Who decides the relay; published as a float in the HEATER and FALLBACK records."""

    AGENT = 0                 # the agent's command, behind Eq. 10
    LOCAL_HYSTERESIS = 1      # agent command stale: Eq. 10 on the measured temperature here
    HOT_HOLD = 2              # reading stale, last seen at or above T_max: off
    APPLIANCE_THERMOSTAT = 3  # no trusted temperature: relay on, appliance thermostat rules
    LEGIONELLA = 4            # weekly anti-legionella cycle: relay on up to legionella_c


@dataclass(frozen=True)
class FailsafeParams:
    """Limits of the fail-safe; the ValueError names the bad parameter."""

    command_timeout_s: float = 1200.0   # a 900 s period plus 5 min of grace
    reading_timeout_s: float = 120.0
    hot_hold_s: float = 1800.0
    legionella: bool = False
    legionella_c: float = 60.0
    legionella_weekday: int = 6         # 0 Monday .. 6 Sunday, local time
    legionella_hour: int = 14           # local hour the cycle starts (midday: PV surplus likely)
    legionella_max_h: float = 4.0
    timezone: str = "Europe/Brussels"

    def __post_init__(self) -> None:
        for name in ("command_timeout_s", "reading_timeout_s", "hot_hold_s", "legionella_max_h"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"fail-safe parameter {name} must be a finite number > 0, got {value!r}")
        if not (math.isfinite(self.legionella_c) and 50.0 <= self.legionella_c <= 80.0):
            raise ValueError(
                f"fail-safe parameter legionella_c must be within [50, 80] C, got {self.legionella_c!r}")
        if self.legionella_weekday not in range(7):
            raise ValueError(f"fail-safe parameter legionella_weekday must be 0..6 (Monday..Sunday), "
                             f"got {self.legionella_weekday!r}")
        if self.legionella_hour not in range(24):
            raise ValueError(f"fail-safe parameter legionella_hour must be 0..23, got {self.legionella_hour!r}")
        try:
            ZoneInfo(self.timezone)
        except (ZoneInfoNotFoundError, ValueError):
            raise ValueError(f"fail-safe parameter timezone: unknown time zone {self.timezone!r}") from None


@dataclass(frozen=True)
class Output:
    u: int
    mode: Mode
    reason: str


def legionella_window_start(now_s: float, params: FailsafeParams) -> float:
    """UTC epoch of the latest scheduled cycle start at or before `now_s` (local weekday/hour)."""
    tz = ZoneInfo(params.timezone)
    local = datetime.fromtimestamp(now_s, tz)
    day = local.date() - timedelta(days=(local.weekday() - params.legionella_weekday) % 7)
    start = datetime(day.year, day.month, day.day, params.legionella_hour, tzinfo=tz)
    if start.timestamp() > now_s:
        start = datetime.combine(day - timedelta(days=7), start.timetz())
    return start.timestamp()


class Failsafe:
    """The bridge's relay decision; holds the little state the rules need (see module doc)."""

    def __init__(self, band: ComfortBand, params: FailsafeParams):
        self.band = band
        self.params = params
        self.u = 1                    # before any decision the appliance thermostat rules
        self.last_hot_s = -math.inf   # last time a fresh reading was at or above legionella_c
        self.last_plausible: tuple[float, float] | None = None  # (stamp_s, t_c)
        self._cycle_done_for = -math.inf
        self._override: tuple[float, int] | None = None   # (command stamp_s, u Eq. 10 forced)

    def step(self, now_s: float, reading: tuple[float, float] | None,
             command: tuple[float, int] | None) -> Output:
        """Relay state for `now_s` from the latest (stamp_s, t_backup_c) and agent command
        (stamp_s, u, fallback); a command the agent flagged as its own safe action (no valid
        reading on its side) counts as none, since this layer may have fresh readings."""
        p, band = self.params, self.band
        fresh = (reading is not None and now_s - reading[0] <= p.reading_timeout_s
                 and band.plausible(reading[1]))
        if fresh:
            self.last_plausible = reading
            if reading[1] >= p.legionella_c:
                self.last_hot_s = reading[0]
        out = self._legionella(now_s)
        if out is None:
            out = self._rules(now_s, reading, command, fresh)
        self.u = out.u
        return out

    def _legionella(self, now_s: float) -> Output | None:
        p = self.params
        if not p.legionella:
            return None
        start = legionella_window_start(now_s, p)
        if start <= self._cycle_done_for:
            return None
        if self.last_hot_s >= start - WEEK_S or now_s - start > p.legionella_max_h * 3600.0:
            self._cycle_done_for = start   # reached legionella_c this week, or out of time
            return None
        return Output(1, Mode.LEGIONELLA, f"anti-legionella cycle: heating to {p.legionella_c:g} C")

    def _agent(self, t_c: float, command: tuple[float, int, bool]) -> int:
        """Eq. 10 on the agent's command; once it overrode the command, hysteresis rules until
        the agent's next command, so the relay does not chatter at a limit meanwhile."""
        overridden = self._override is not None and self._override[0] == command[0]
        u = self._override[1] if overridden else int(command[1])
        applied = int(backup_action(t_c, u, self.band))
        if overridden or applied != int(command[1]):
            self._override = (command[0], applied)
        return applied

    def _rules(self, now_s, reading, command, fresh: bool) -> Output:
        p, band = self.params, self.band
        if fresh:
            t_c = reading[1]
            if command is not None and now_s - command[0] <= p.command_timeout_s and not command[2]:
                return Output(self._agent(t_c, command), Mode.AGENT, "")
            if command is None:
                age = "no agent command yet"
            elif command[2]:
                age = "the agent took its safe action (it has no valid reading)"
            else:
                age = f"agent command {now_s - command[0]:.0f} s old (limit {p.command_timeout_s:g} s)"
            return Output(int(backup_action(t_c, self.u, band)), Mode.LOCAL_HYSTERESIS,
                          f"{age}: local hysteresis (Eq. 10) on T_b = {t_c:.1f} C")
        if reading is None:
            why = "no temperature reading yet"
        elif not band.plausible(reading[1]):
            why = f"implausible temperature {reading[1]!r} C"
        else:
            why = f"temperature reading {now_s - reading[0]:.0f} s old (limit {p.reading_timeout_s:g} s)"
        last = self.last_plausible
        if last is not None and last[1] >= band.t_max_c and now_s - last[0] <= p.hot_hold_s:
            return Output(0, Mode.HOT_HOLD, f"{why}; last seen {last[1]:.1f} C >= T_max "
                                            f"{now_s - last[0]:.0f} s ago: off")
        return Output(1, Mode.APPLIANCE_THERMOSTAT, f"{why}: relay on, the appliance thermostat rules")


MISMATCH_RESEND_S = 1.0


class RelayLink:
    """When the bridge sends the relay state it decided over MQTT (pure; times are arguments).

    Sends a change at once, and the same state again every `republish_s`; after a (re)connect at
    once, and again when the device reports another state than sent `mismatch_s` after sending
    (a lost command, e.g. the device reconnected to the broker after the bridge). Just after a
    (re)connect with no fresh reading yet, a stale-reading fallback is held back for up to
    `reading_timeout_s`, so an outage does not end with a needless switch; a state the user
    ordered (the pause switch) is never held back. `mono_s` is a monotonic clock (intervals);
    `now_s` and report stamps are wall time.
    """

    def __init__(self, republish_s: float, reading_timeout_s: float, mismatch_s: float = MISMATCH_RESEND_S):
        self.republish_s, self.reading_timeout_s, self.mismatch_s = republish_s, reading_timeout_s, mismatch_s
        self.sent: tuple[int, float] | None = None   # (u, mono_s sent)
        self.connected_at = -math.inf

    def reconnected(self, mono_s: float) -> None:
        self.sent, self.connected_at = None, mono_s

    def due(self, out: Output, mono_s: float, now_s: float, reported: tuple[float, float] | None,
            ordered: bool = False) -> bool:
        """Send `out.u` now? `reported` is the device's last (stamp_s, relay state), if any;
        `ordered`: the user asked for `out` (the pause switch), so it goes whatever the
        connection's age, even in a mode that is otherwise a stale-reading fallback."""
        if not ordered and mono_s - self.connected_at < self.reading_timeout_s and out.mode in (
                Mode.APPLIANCE_THERMOSTAT, Mode.HOT_HOLD):
            return False
        if self.sent is None or self.sent[0] != out.u or mono_s - self.sent[1] >= self.republish_s:
            return True
        return (reported is not None and math.isfinite(reported[1]) and reported[1] != out.u
                and mono_s - self.sent[1] >= self.mismatch_s and now_s - reported[0] < self.mismatch_s)

    def mark_sent(self, u: int, mono_s: float) -> bool:
        """Record a send; True when it changed the relay state last sent."""
        changed = self.sent is None or self.sent[0] != u
        self.sent = (u, mono_s)
        return changed
