"""Forecasts an MPC can really have, learned online from what one house's controller observed.

- `Profile`: mean per (weekday, local quarter of day), for the inflexible load [W] and the heat
  the hot-water draws take [J per step]. An empty bin falls back to that quarter's mean over all
  weekdays, then to the mean of everything seen, then to 0.
- `PVHistory`: the last observed PV power per local quarter (persistence: yesterday's profile),
  and the clear-sky index of the last full day (observed / clear-sky energy) to scale a
  clear-sky profile with.

Draws are never measured by the controller: `TankModel.estimate_draw_j` infers each step's draw
heat from the heat balance of two mean-temperature readings and the element's power (on a real
heater: the bridge's mean temperature estimate and measured power, or u x rated power).
"""

from __future__ import annotations

from datetime import datetime
from zoneinfo import ZoneInfo

import numpy as np

QUARTERS = 96


def weekday_quarter(stamp_s: float, tz: ZoneInfo) -> tuple[int, int]:
    """(local weekday 0 = Monday, local quarter of day 0..95) of a step's start."""
    local = datetime.fromtimestamp(stamp_s, tz)
    return local.weekday(), (local.hour * 60 + local.minute) // 15


def weekday_quarters(stamps_s: np.ndarray, tz: ZoneInfo) -> tuple[np.ndarray, np.ndarray]:
    """weekday_quarter of every stamp; vectorised when the UTC offset is the same at both ends
    (every window but the two a year that span a DST change)."""
    first, last = (datetime.fromtimestamp(float(s), tz).utcoffset().total_seconds()
                   for s in (stamps_s[0], stamps_s[-1]))
    if first != last:
        wq = np.array([weekday_quarter(s, tz) for s in np.asarray(stamps_s).tolist()])
        return wq[:, 0], wq[:, 1]
    local = np.asarray(stamps_s, dtype=float) + first
    days = np.floor_divide(local, 86400.0)
    weekday = ((days + 3) % 7).astype(int)  # 1970-01-01: a Thursday
    return weekday, (np.floor_divide(local - days * 86400.0, 900.0)).astype(int)


class Profile:
    """Running means and spreads per (weekday, quarter): sums, squared sums and counts, so the
    state is three arrays."""

    def __init__(self) -> None:
        self.sums = np.zeros((7, QUARTERS))
        self.sq_sums = np.zeros((7, QUARTERS))
        self.counts = np.zeros((7, QUARTERS))

    def add(self, weekday: int, quarter: int, value: float) -> None:
        self.sums[weekday, quarter] += value
        self.sq_sums[weekday, quarter] += value * value
        self.counts[weekday, quarter] += 1

    def predict(self, weekday: np.ndarray, quarter: np.ndarray, sigmas: float = 0.0) -> np.ndarray:
        """The bin's mean (+ `sigmas` standard deviations: a cautious forecast of a quantity,
        such as the draws, whose surprises cost comfort rather than money)."""
        total = self.counts.sum()
        if total == 0:
            return np.zeros(len(weekday))
        out = []
        for sums in (self.sums, self.sq_sums) if sigmas else (self.sums,):
            overall = sums.sum() / total
            q_counts = self.counts.sum(axis=0)
            q_mean = np.where(q_counts > 0, sums.sum(axis=0) / np.maximum(q_counts, 1), overall)
            c = self.counts[weekday, quarter]
            out.append(np.where(c > 0, sums[weekday, quarter] / np.maximum(c, 1), q_mean[quarter]))
        if not sigmas:
            return out[0]
        mean, mean_sq = out
        return mean + sigmas * np.sqrt(np.maximum(mean_sq - mean * mean, 0.0))


class PVHistory:
    """Last observed PV [W] per quarter, and yesterday's clear-sky index."""

    def __init__(self) -> None:
        self.last_w = np.zeros(QUARTERS)
        self.seen = np.zeros(QUARTERS, dtype=bool)
        self.day_sum_w = np.zeros(2)    # observed, clear-sky: sums of the day being observed
        self.index = 1.0                # clear-sky index of the last complete day
        self.day = -1

    def add(self, day: int, quarter: int, pv_w: float, clear_sky_w: float = float("nan")) -> None:
        if day != self.day:
            if self.day >= 0 and self.day_sum_w[1] > 0:
                self.index = float(np.clip(self.day_sum_w[0] / self.day_sum_w[1], 0.0, 1.2))
            self.day_sum_w[:] = 0.0
            self.day = day
        self.last_w[quarter] = pv_w
        self.seen[quarter] = True
        if np.isfinite(clear_sky_w):
            self.day_sum_w += (pv_w, clear_sky_w)

    def persistence(self, quarter: np.ndarray) -> np.ndarray:
        return np.where(self.seen[quarter], self.last_w[quarter], 0.0)
