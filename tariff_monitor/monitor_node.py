"""Tariff monitor node: meters each step (Eq. 5, 6) and publishes month peak, MMP and bill (Eq. 1-3)."""

from __future__ import annotations

from rclpy.node import Node

from msg_schemas.contract import EWH_POWER, HOUSEHOLD, TARIFF
from msg_schemas.convert import to_msg
from msg_schemas.lockstep import StepJoin
from msg_schemas.rosnode import dataclass_from_params, declare, record_publisher, record_subscription, run
from tariff_monitor.tariff import TariffMeter, TariffParams


class TariffMonitorNode(Node):
    def __init__(self, **kwargs):
        super().__init__("tariff_monitor", **kwargs)
        self.step_s = declare(self, "step_s", 900.0)
        self.meter = TariffMeter(dataclass_from_params(self, TariffParams), step_s=self.step_s)
        self.tariff_pub = record_publisher(self, TARIFF)
        self.join = StepJoin("household", "power")
        self.household_sub = record_subscription(self, HOUSEHOLD, self.on_household)
        self.power_sub = record_subscription(self, EWH_POWER, self.on_power)

    def on_household(self, values: dict) -> None:
        self.on_record("household", values)

    def on_power(self, values: dict) -> None:
        self.on_record("power", values)

    def on_record(self, stream: str, values: dict) -> None:
        previous = self.join.last_stamp_s
        step = self.join.add(stream, values)
        if step is None:
            return
        stamp = values["stamp_s"]
        if previous is not None and stamp - previous > self.step_s:
            self.get_logger().warning(
                f"metering gap: {round((stamp - previous) / self.step_s) - 1} step(s) missing "
                f"before stamp {stamp:.0f}")
        household, power = step["household"], step["power"]
        self.meter.add(stamp, power["p_ewh_w"], household["load_w"], household["pv_w"])
        self.tariff_pub.publish(to_msg(TARIFF, {
            "stamp_s": stamp, "month_peak_kw": self.meter.month_peak_kw, "mmp_kw": self.meter.mmp_kw,
            "bill_eur": self.meter.bill().total_eur, "offtake_kwh": self.meter.offtake_kwh,
            "self_consumption_ratio": self.meter.self_consumption_ratio}))


def main(args=None) -> None:
    run(TariffMonitorNode, args)


if __name__ == "__main__":
    main()
