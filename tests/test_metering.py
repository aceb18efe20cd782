"""When the tariff monitor meters, on either clock, without ROS (tariff_monitor.metering)."""

import subprocess
import sys
from zoneinfo import ZoneInfo

import pytest

from tariff_monitor.metering import LockstepMetering, PeriodMetering
from tariff_monitor.tariff import TariffMeter, TariffParams

T0 = 1633039200.0   # 2021-10-01 00:00 Europe/Brussels: a quarter-hour boundary
BRUSSELS = ZoneInfo("Europe/Brussels")


def inputs(stamp_s, load_w=500.0, pv_w=0.0):
    return {"stamp_s": stamp_s, "pv_w": pv_w, "load_w": load_w, "draw_l": 0.0, "f_e": 0.0, "f_p_w": 0.0}


def power(stamp_s, p_ewh_w=2400.0):
    return {"stamp_s": stamp_s, "p_ewh_w": p_ewh_w, "t_outlet_c": 50.0, "cutout": 0.0, "u_applied": 1.0,
            "decided_by": 0.0}


def test_a_simulated_step_is_metered_once_both_its_records_are_in_and_a_gap_is_named():
    metering = LockstepMetering(TariffMeter(TariffParams(), step_s=900.0), 900.0)
    expected = TariffMeter(TariffParams(), step_s=900.0)
    assert metering.on_record("power", power(T0)) == []
    [(kind, tariff)] = metering.on_record("household", inputs(T0, pv_w=1000.0))
    expected.add(T0, 2400.0, 500.0, 1000.0)
    assert kind == "tariff" and tariff == {
        "stamp_s": T0, "month_peak_kw": expected.month_peak_kw, "mmp_kw": expected.mmp_kw,
        "bill_eur": expected.bill().total_eur, "offtake_kwh": expected.offtake_kwh,
        "self_consumption_ratio": expected.self_consumption_ratio}
    metering.on_record("household", inputs(T0 + 3 * 900.0))
    warning, (kind, tariff) = metering.on_record("power", power(T0 + 3 * 900.0))
    assert warning == ("warning", f"metering gap: 2 step(s) missing before stamp {T0 + 2700.0:.0f}")
    assert tariff["stamp_s"] == T0 + 2700.0


def test_a_wall_clock_period_is_metered_when_it_ends_from_the_meters_quarter_average():
    metering = PeriodMetering(TariffMeter(TariffParams(), step_s=900.0), 900.0, 60.0, BRUSSELS, T0 + 10.0)
    for t in range(20, 900, 10):
        metering.on_grid({"stamp_s": T0 + t, "net_w": 800.0, "quarter_avg_w": 3200.0})
        metering.on_heater({"stamp_s": T0 + t, "p_ewh_w": 2400.0})
    assert metering.tick(T0 + 899.0) == []
    [(kind, tariff)] = metering.tick(T0 + 900.5)
    assert kind == "tariff" and tariff["stamp_s"] == T0 and tariff["month_peak_kw"] == pytest.approx(3.2)
    assert metering.tick(T0 + 901.0) == []                     # the next period has not ended
    assert metering.tick(T0 + 1800.5) == [
        ("warning", f"metering gap: no fresh P1 data for the period from {T0 + 900.0:.0f}")]


def test_a_period_without_heater_power_counts_the_heater_as_off_and_says_so():
    metering = PeriodMetering(TariffMeter(TariffParams(), step_s=900.0), 900.0, 60.0, BRUSSELS, T0)
    metering.on_grid({"stamp_s": T0 + 890.0, "net_w": 800.0, "quarter_avg_w": 1000.0})
    note, (kind, tariff) = metering.tick(T0 + 900.0)
    assert note == ("warning", f"period from {T0:.0f}: no heater power: EWH counted as 0 W")
    assert tariff["offtake_kwh"] == pytest.approx(0.25)
    with pytest.raises(ValueError, match="parameter stale_s must be > 0"):
        PeriodMetering(TariffMeter(TariffParams(), step_s=900.0), 900.0, 0.0, BRUSSELS, T0)


def test_it_imports_no_rclpy():
    code = "import sys, tariff_monitor.metering; print('rclpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
