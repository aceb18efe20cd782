"""The rule-based controllers of the paper: hysteresis HC and the fixed-window RBC (Sec. 3.1)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime
from typing import ClassVar
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from ewh_control.control.decision import Observation


@dataclass(frozen=True)
class HysteresisController:
    """HC, the paper's baseline: keep the previous command and let Eq. 10 switch at the limits.

    With H on top this heats from T_min up to T_max and then rests until T_b falls to T_min again.
    """

    name: ClassVar[str] = "hc"

    def act(self, obs: Observation) -> int:
        return int(obs.u_prev)


@dataclass(frozen=True)
class RuleBasedController:
    """RBC (paper Sec. 3.1): ask for heat during `duration_h` hours from `t_rbc_h` local time.

    Outside the window it is the hysteresis controller; the backup H still stops it at T_max.
    The paper runs t_rbc_h in {10, 11, 12, 13} and reports the best per house.
    """

    name: ClassVar[str] = "rbc"
    t_rbc_h: float = 11.0
    duration_h: float = 4.0
    timezone: str = "Europe/Brussels"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.t_rbc_h) and 0.0 <= self.t_rbc_h < 24.0):
            raise ValueError(f"parameter t_rbc_h must be within [0, 24) h, got {self.t_rbc_h!r}")
        if not (math.isfinite(self.duration_h) and 0.0 < self.duration_h <= 24.0):
            raise ValueError(f"parameter duration_h must be within (0, 24] h, got {self.duration_h!r}")
        try:
            object.__setattr__(self, "_tz", ZoneInfo(self.timezone))
        except (ZoneInfoNotFoundError, ValueError):
            raise ValueError(f"parameter timezone: unknown time zone {self.timezone!r}") from None

    def act(self, obs: Observation) -> int:
        local = datetime.fromtimestamp(obs.stamp_s, self._tz)
        hours_in = (local.hour + local.minute / 60.0 - self.t_rbc_h) % 24.0
        return 1 if hours_in < self.duration_h else int(obs.u_prev)
