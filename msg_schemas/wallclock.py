"""Wall-clock periods on a real heater (pure): local-time boundaries and held-signal means.

On hardware the agent decides, and the tariff monitor meters, on the boundaries of local time
periods (quarter hours of Europe/Brussels by default), from the latest measured values instead of
the simulator's lockstep records.
"""

from __future__ import annotations

import math
from collections import deque
from datetime import datetime
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError


def check_period(period_s: float, timezone: str) -> ZoneInfo:
    """The time zone, after checking that `period_s` tiles a local day; errors name the parameter."""
    if not (math.isfinite(period_s) and 0 < period_s <= 86400 and (86400 / period_s).is_integer()):
        raise ValueError(f"parameter period_s must divide a day (e.g. 900 or a few seconds), got {period_s!r}")
    try:
        return ZoneInfo(timezone)
    except (ZoneInfoNotFoundError, ValueError):
        raise ValueError(f"parameter timezone: unknown time zone {timezone!r}") from None


def period_start(now_s: float, period_s: float, tz: ZoneInfo) -> float:
    """UTC epoch of the start of the local period holding `now_s` (periods count from local midnight)."""
    local = datetime.fromtimestamp(now_s, tz)
    midnight = datetime(local.year, local.month, local.day, tzinfo=tz).timestamp()
    return midnight + math.floor((now_s - midnight) / period_s) * period_s


class HeldSignal:
    """A sampled value held from each sample on, for at most `hold_s`; mean over an interval.

    Samples must arrive in time order (each is the latest value); older ones than the kept window
    are dropped, so memory stays bounded.
    """

    def __init__(self, hold_s: float, keep_s: float):
        self.hold_s = hold_s
        self.keep_s = keep_s
        self.samples: deque[tuple[float, float]] = deque()

    def add(self, stamp_s: float, value: float) -> None:
        if self.samples and stamp_s < self.samples[-1][0]:
            return
        if math.isfinite(value):
            self.samples.append((stamp_s, value))
        while self.samples and self.samples[0][0] < stamp_s - self.keep_s:
            self.samples.popleft()

    def mean(self, start_s: float, end_s: float) -> tuple[float, float]:
        """(time-weighted mean over [start_s, end_s), share of the interval covered by samples)."""
        total = covered = 0.0
        items = list(self.samples)
        for i, (t, v) in enumerate(items):
            until = min(t + self.hold_s, items[i + 1][0] if i + 1 < len(items) else math.inf, end_s)
            lo, hi = max(t, start_s), until
            if hi > lo:
                total += v * (hi - lo)
                covered += hi - lo
        if covered == 0:
            return math.nan, 0.0
        return total / covered, covered / (end_s - start_s)
