"""Tariff monitor node: meters each step (Eq. 5, 6) and publishes month peak, MMP and bill (Eq. 1-3).

`clock_mode: sim` (default) meters the lockstep records of each step; off the loop's critical
path, it takes them in batches (rosnode.PolledRecords) instead of waking for each.
`clock_mode: wall` (a real house) meters each local period of `step_s` (quarter hours of the
tariff's time zone) when it ends, from the latest P1 telegrams and heater power
(tariff_monitor.live); values older than `stale_s` do not count, and a period neither covers is
logged as a metering gap. When a step is
metered is tariff_monitor.metering's; this node is the ROS wiring.
"""

from __future__ import annotations

import time

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from msg_schemas.contract import EWH_POWER, HOUSEHOLD, TARIFF
from msg_schemas.convert import to_cdr
from msg_schemas.hardware import GRID, HEATER
from msg_schemas.rosnode import (
    PolledRecords,
    dataclass_from_params,
    declare,
    record_publisher,
    record_subscription,
    run,
)
from msg_schemas.wallclock import check_period
from tariff_monitor.metering import LockstepMetering, PeriodMetering
from tariff_monitor.tariff import TariffMeter, TariffParams


class TariffMonitorNode(Node):
    def __init__(self, **kwargs):
        super().__init__("tariff_monitor", **kwargs)
        step_s = declare(self, "step_s", 900.0, "metering step (s)")
        params = dataclass_from_params(self, TariffParams)
        meter = TariffMeter(params, step_s=step_s)
        self.tariff_pub = record_publisher(self, TARIFF)
        self.records: PolledRecords | None = None
        clock_mode = declare(self, "clock_mode", "sim", "sim: meter each simulated step; wall: "
                             "each local quarter hour of real time, from /grid and /ewh/heater")
        if clock_mode == "sim":
            self.metering = metering = LockstepMetering(meter, step_s)
            self.records = PolledRecords(self)
            self.records.add(HOUSEHOLD, lambda v, _: self.send(metering.on_record("household", v)))
            self.records.add(EWH_POWER, lambda v, _: self.send(metering.on_record("power", v)))
        elif clock_mode == "wall":
            tz = check_period(step_s, params.timezone)
            stale_s = declare(self, "stale_s", 60.0, "wall mode: a reading older than this (s) is missing")
            self.metering = metering = PeriodMetering(meter, step_s, stale_s, tz, time.time())
            self.grid_sub = record_subscription(self, GRID, metering.on_grid)
            self.heater_sub = record_subscription(self, HEATER, metering.on_heater)
            self.timer = self.create_timer(min(step_s / 20.0, 0.5), lambda: self.send(metering.tick(time.time())),
                                           clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            raise ValueError(f"parameter clock_mode must be 'sim' or 'wall', got {clock_mode!r}")

    def destroy_node(self) -> None:
        if self.records is not None:
            self.records.destroy()
        super().destroy_node()

    def send(self, actions) -> None:
        for kind, payload in actions:
            if kind == "tariff":
                self.tariff_pub.publish(to_cdr(TARIFF, payload))
            else:
                self.get_logger().warning(payload)


def main(args=None) -> None:
    run(TariffMonitorNode, args)


if __name__ == "__main__":
    main()
