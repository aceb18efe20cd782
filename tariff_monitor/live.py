"""Wall-clock metering of a real house (pure): the latest P1 and heater values -> one period.

For the period [start, end) the net power is the meter's own running quarter-hour average (OBIS
1.4.0) from the last telegram of the period when there is one (it is the figure the DNO bills the
capacity tariff on; it counts offtake only, so a period that also injected meters no injection),
else the time-weighted mean of the instantaneous net power samples. The EWH power is the
time-weighted mean of the heater's reported element power. Eq. 5 and Eq. 6 only need net and EWH
power: with load = max(net - ewh, 0) and pv = max(ewh - net, 0), TariffMeter computes the same net
power and EWH self-consumption as from the true load and PV.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from msg_schemas.wallclock import HeldSignal


@dataclass(frozen=True)
class Period:
    """What TariffMeter.add needs for one period, and where the net power came from."""

    p_ewh_w: float
    p_load_w: float
    p_pv_w: float
    net_source: str
    note: str = ""


class LiveMeterInputs:
    """Held P1 and heater samples; `close` turns one period into TariffMeter inputs."""

    def __init__(self, period_s: float, stale_s: float, min_coverage: float = 0.5):
        keep = 2 * period_s + stale_s
        self.net = HeldSignal(stale_s, keep)
        self.ewh = HeldSignal(stale_s, keep)
        self.stale_s = stale_s
        self.min_coverage = min_coverage
        self.meter_average: tuple[float, float] | None = None  # (stamp_s, W) of the last telegram

    def add_grid(self, stamp_s: float, net_w: float, quarter_avg_w: float) -> None:
        self.net.add(stamp_s, net_w)
        if math.isfinite(quarter_avg_w):
            self.meter_average = (stamp_s, quarter_avg_w)

    def add_heater(self, stamp_s: float, p_ewh_w: float) -> None:
        self.ewh.add(stamp_s, p_ewh_w)

    def close(self, start_s: float, end_s: float) -> Period | None:
        """Inputs of [start_s, end_s), or None when neither source covers the period."""
        avg = self.meter_average
        if avg is not None and max(start_s, end_s - self.stale_s) <= avg[0] < end_s:
            net_w, source = avg[1], "P1 quarter average"
        else:
            net_w, coverage = self.net.mean(start_s, end_s)
            if coverage < self.min_coverage:
                return None
            source = "mean of P1 net power"
        ewh_w, coverage = self.ewh.mean(start_s, end_s)
        note = ""
        if coverage < self.min_coverage:
            ewh_w, note = 0.0, "no heater power: EWH counted as 0 W"
        return Period(ewh_w, max(net_w - ewh_w, 0.0), max(ewh_w - net_w, 0.0), source, note)
