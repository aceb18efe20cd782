"""Household data playback: publishes the inputs of the step that /clock has reached.

Driven by simulated time: every /clock tick at a step start t_k publishes that step's PV, load
and hot-water draw. A repeated tick (the plant asking again) publishes the step again.
The `house` parameter names a built-in household or a measured data file (ewh_sim/importer.py);
a file that cannot be read stops the node at start-up with the importer's message.
"""

from __future__ import annotations

from datetime import datetime
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from rclpy.node import Node

from ewh_sim.forecast import house_forecast_features
from ewh_sim.importer import load_house
from msg_schemas.contract import HOUSEHOLD
from msg_schemas.convert import to_cdr
from msg_schemas.lockstep import step_index
from msg_schemas.rosnode import (
    clock_subscription,
    declare,
    parameters_declared,
    record_publisher,
    run,
)


class PlaybackNode(Node):
    def __init__(self, **kwargs):
        super().__init__("household_playback", **kwargs)
        house = declare(self, "house", "default", "built-in house name or a CSV/Parquet file")
        days = declare(self, "days", 0, "play the first DAYS days of the data (0: all of it)", at_least=0)
        seed = declare(self, "seed", 0, "seed of the generated default house")
        gap_policy = declare(self, "gap_policy", "refuse", "missing intervals in a file: refuse, "
                             "zero (no PV, mean load, no draw) or interpolate")
        timezone = declare(self, "timezone", "Europe/Brussels", "zone of a file's naive timestamps")
        parameters_declared(self)
        try:
            zone = ZoneInfo(timezone)
        except (ZoneInfoNotFoundError, ValueError):
            raise ValueError(f"parameter timezone: unknown time zone {timezone!r}; use an IANA name "
                             "such as Europe/Brussels") from None
        self.data = load_house(house, days=days, seed=seed, gap_policy=gap_policy, timezone=timezone)
        # the house's local time, as the tariff and the progress bar read it; info, as the
        # start-up line of every node, so --log-level hides or shows both
        start = datetime.fromtimestamp(self.data.start_s, zone)
        self.get_logger().info(f"household {self.data.name}: {len(self.data)} steps of "
                               f"{self.data.step_s:g} s from {start:%Y-%m-%d %H:%M %Z} ({timezone})")
        self.f_e, self.f_p_w = house_forecast_features(self.data)  # perfect day-ahead (paper)
        self.household_pub = record_publisher(self, HOUSEHOLD)
        self.clock_sub = clock_subscription(self, self.on_clock)

    def on_clock(self, stamp: float) -> None:
        k = step_index(stamp, self.data.start_s, self.data.step_s, len(self.data))
        if k is None:
            self.get_logger().error(
                f"/clock {stamp:.3f} is not a step start inside the data "
                f"({len(self.data)} steps from {self.data.start_s:.0f})", throttle_duration_sec=5.0)
            return
        self.household_pub.publish(to_cdr(HOUSEHOLD, {
            "stamp_s": stamp, "pv_w": self.data.pv_w[k], "load_w": self.data.load_w[k],
            "draw_l": self.data.draw_l[k], "f_e": self.f_e[k], "f_p_w": self.f_p_w[k]}))


def main(args=None) -> None:
    run(PlaybackNode, args)


if __name__ == "__main__":
    main()
