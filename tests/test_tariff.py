"""Tariff module against hand calculations (paper Eq. 1, 2, 3, 5, 6)."""

from datetime import datetime
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from tariff_monitor.tariff import (
    Bill,
    TariffMeter,
    TariffParams,
    ewh_self_consumption_w,
    net_power_w,
)

BRUSSELS = ZoneInfo("Europe/Brussels")
QUARTER_S = 900.0
# Round prices so the hand calculations stay readable; capacity price as in the paper.
PRICES = TariffParams(
    energy_price_eur_per_kwh=0.30,
    energy_tax_eur_per_kwh=0.05,
    fixed_tax_eur_per_year=100.0,
    injection_price_eur_per_kwh=0.04,
)


def local_s(year, month, day, hour=0, minute=0):
    """UTC epoch seconds of a Brussels wall-clock time."""
    return datetime(year, month, day, hour, minute, tzinfo=BRUSSELS).timestamp()


# --- Eq. 5 and Eq. 6 -------------------------------------------------------------


@pytest.mark.parametrize(
    "ewh, load, pv, net, sc",
    [
        # pv < load: no surplus -> sc 0; net = 2000 + 800 - 300 = 2500
        (2000.0, 800.0, 300.0, 2500.0, 0.0),
        # pv > load + ewh: surplus 5000 - 500 = 4500 capped by ewh 2000; net = -2500
        (2000.0, 500.0, 5000.0, -2500.0, 2000.0),
        # surplus smaller than ewh: surplus 1500 - 500 = 1000 < 2000; net = 1000
        (2000.0, 500.0, 1500.0, 1000.0, 1000.0),
        # ewh = 0: sc 0 whatever the surplus; net = 0 + 400 - 1000 = -600
        (0.0, 400.0, 1000.0, -600.0, 0.0),
    ],
)
def test_net_power_eq5_and_self_consumption_eq6_scalars(ewh, load, pv, net, sc):
    got_net = net_power_w(ewh, load, pv)
    got_sc = ewh_self_consumption_w(ewh, load, pv)
    assert type(got_net) is float and got_net == net
    assert type(got_sc) is float and got_sc == sc


def test_net_power_eq5_and_self_consumption_eq6_broadcast():
    ewh = np.array([[0.0], [2000.0]])  # column
    load = np.array([500.0, 500.0, 500.0])  # row
    pv = 1500.0  # scalar
    # net[i, j] = ewh[i] + 500 - 1500 ; sc[i, j] = min(1000, ewh[i])
    net = net_power_w(ewh, load, pv)
    sc = ewh_self_consumption_w(ewh, load, pv)
    assert net.dtype == np.float64 and net.shape == (2, 3)
    np.testing.assert_array_equal(net, [[-1000.0] * 3, [1000.0] * 3])
    np.testing.assert_array_equal(sc, [[0.0] * 3, [1000.0] * 3])
    # integer inputs still give float64
    assert net_power_w(np.array([1, 2]), 0, 0).dtype == np.float64


# --- months, floor, injection ------------------------------------------------------


def test_october_2021_has_2980_local_quarters():
    # DST ends 31 Oct 2021: 31 days * 96 + 4 extra quarters of the repeated hour.
    assert (local_s(2021, 11, 1) - local_s(2021, 10, 1)) / QUARTER_S == 31 * 96 + 4 == 2980
    meter = TariffMeter(PRICES)
    stamps = local_s(2021, 10, 1) + QUARTER_S * np.arange(2980)
    meter.add_many(stamps, 0.0, 500.0, 0.0)
    # every quarter of that month metered, nothing else: exactly one twelfth of a year
    assert meter.monthly_peaks_kw == [("2021-10", 2.5)]
    assert meter.covered_year_fraction == 1.0 / 12.0


def test_month_is_local_month_of_start_stamp():
    meter = TariffMeter(PRICES)
    # 2021-09-30 23:45 local (21:45 UTC) -> September; 2021-10-01 00:00 local
    # (2021-09-30 22:00 UTC, still "September" in UTC) -> October
    meter.add(local_s(2021, 9, 30, 23, 45), 0.0, 3000.0, 0.0)
    meter.add(local_s(2021, 10, 1, 0, 0), 0.0, 4000.0, 0.0)
    assert meter.monthly_peaks_kw == [("2021-09", 3.0), ("2021-10", 4.0)]
    assert meter.month_peak_kw == 4.0


def test_floor_2_5_kw():
    meter = TariffMeter(PRICES)
    assert meter.month_peak_kw == 2.5 and meter.mmp_kw == 2.5  # empty meter
    start = local_s(2021, 10, 5, 18)
    # max offtake 1.2 kW (< 2.5) -> month peak floored at 2.5
    meter.add_many(start + QUARTER_S * np.arange(3), 0.0, [800.0, 1200.0, 1000.0], 0.0)
    assert meter.month_peak_kw == 2.5
    assert meter.monthly_peaks_kw == [("2021-10", 2.5)]
    assert meter.mmp_kw == 2.5


def test_injection_only_month():
    meter = TariffMeter(PRICES)
    start = local_s(2021, 10, 10, 12)
    # 4 quarters, pv 5000 > load 500 + ewh 2000: net = -2500 W each
    meter.add_many(start + QUARTER_S * np.arange(4), 2000.0, 500.0, 5000.0)
    assert meter.month_peak_kw == 2.5
    assert meter.mmp_kw == 2.5
    assert meter.offtake_kwh == 0.0
    # injection 4 * 2.5 kW * 0.25 h = 2.5 kWh
    assert meter.injection_kwh == pytest.approx(2.5, abs=1e-12)
    # ewh 4 * 2 kW * 0.25 h = 2 kWh, all from PV surplus (4500 W >= 2000 W)
    assert meter.ewh_kwh == pytest.approx(2.0, abs=1e-12)
    assert meter.self_consumed_kwh == pytest.approx(2.0, abs=1e-12)
    assert meter.self_consumption_ratio == pytest.approx(1.0, abs=1e-12)
    bill = meter.bill()
    assert bill.energy_eur == 0.0 and bill.energy_tax_eur == 0.0
    # capacity at the floor: 47.78 * 2.5 * (4 / 2980) / 12 = 477.8 / 2980 / 12 = 0.0133613 EUR
    assert bill.capacity_eur == pytest.approx(47.78 * 2.5 * 4 / 2980 / 12, rel=1e-12)
    assert bill.capacity_eur == pytest.approx(0.0133613, abs=1e-7)
    # injection credit 0.04 * 2.5 = 0.10 EUR
    assert bill.injection_credit_eur == pytest.approx(0.10, abs=1e-12)


# --- hand-computed bills ----------------------------------------------------------


def test_two_month_bill_by_hand():
    meter = TariffMeter(PRICES)
    oct_start = local_s(2021, 10, 10, 12)
    nov_start = local_s(2021, 11, 10, 12)
    stamps = np.concatenate(
        [oct_start + QUARTER_S * np.arange(4), nov_start + QUARTER_S * np.arange(4)]
    )
    #               ewh     load    pv       net    offtake kWh  inject kWh  sc W
    # Oct q1        2000    1000    0       3000    0.75
    # Oct q2           0     500    0        500    0.125
    # Oct q3        2000     300 4000      -1700                 0.425       2000
    # Oct q4           0     800  200        600    0.15
    # Nov q1        2000    2400    0       4400    1.1
    # Nov q2           0     400    0        400    0.1
    # Nov q3        2000     500 1000       1500    0.375                     500
    # Nov q4           0       0 1000      -1000                 0.25
    ewh = [2000, 0, 2000, 0, 2000, 0, 2000, 0]
    load = [1000, 500, 300, 800, 2400, 400, 500, 0]
    pv = [0, 0, 4000, 200, 0, 0, 1000, 1000]
    meter.add_many(stamps, ewh, load, pv)

    # peaks: Oct 3.0 kW, Nov 4.4 kW; MMP over the 2 months present = 3.7 kW
    assert meter.monthly_peaks_kw == [("2021-10", 3.0), ("2021-11", 4.4)]
    assert meter.month_peak_kw == 4.4
    assert meter.mmp_kw == pytest.approx(3.7, abs=1e-12)
    # offtake 0.75+0.125+0.15 + 1.1+0.1+0.375 = 2.6 kWh ; injection 0.425+0.25 = 0.675
    assert meter.offtake_kwh == pytest.approx(2.6, abs=1e-12)
    assert meter.injection_kwh == pytest.approx(0.675, abs=1e-12)
    # ewh 4 quarters * 2 kW * 0.25 h = 2.0 kWh ; sc (2000 + 500) W * 0.25 h = 0.625 kWh
    assert meter.ewh_kwh == pytest.approx(2.0, abs=1e-12)
    assert meter.self_consumed_kwh == pytest.approx(0.625, abs=1e-12)
    assert meter.self_consumption_ratio == pytest.approx(0.3125, abs=1e-12)
    # covered: (4/2980 + 4/2880) / 12 = (0.0013422819 + 0.0013888889) / 12 = 0.000227597564
    covered = (4 / 2980 + 4 / 2880) / 12
    assert meter.covered_year_fraction == pytest.approx(covered, rel=1e-12)
    assert meter.covered_year_fraction == pytest.approx(0.000227597564, rel=1e-9)

    bill = meter.bill()
    # energy 0.30 * 2.6 = 0.78 ; energy tax 0.05 * 2.6 = 0.13
    assert bill.energy_eur == pytest.approx(0.78, abs=1e-12)
    assert bill.energy_tax_eur == pytest.approx(0.13, abs=1e-12)
    # capacity 47.78 * 3.7 * 0.000227597564 = 176.786 * 0.000227597564 = 0.0402361 EUR
    assert bill.capacity_eur == pytest.approx(0.0402361, abs=1e-7)
    # fixed 100 * 0.000227597564 = 0.0227598 EUR
    assert bill.fixed_tax_eur == pytest.approx(0.0227598, abs=1e-7)
    # injection credit 0.04 * 0.675 = 0.027 EUR
    assert bill.injection_credit_eur == pytest.approx(0.027, abs=1e-12)
    # total 0.78 + 0.0402361 + 0.13 + 0.0227598 - 0.027 = 0.9459959 EUR
    assert bill.total_eur == pytest.approx(0.9459959, abs=1e-6)


# Floored month peaks of the synthetic year below, by hand:
# raw spikes  1.0 2.0 3.0 4.0 5.0 6.0 7.0 3.5 2.5 4.5 2.2 8.0  (kW)
# floored     2.5 2.5 3.0 4.0 5.0 6.0 7.0 3.5 2.5 4.5 2.5 8.0  sum 51.0 -> MMP 4.25 kW
YEAR_SPIKES_KW = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 3.5, 2.5, 4.5, 2.2, 8.0]
YEAR_LABELS = [
    "2021-10", "2021-11", "2021-12", "2022-01", "2022-02", "2022-03",
    "2022-04", "2022-05", "2022-06", "2022-07", "2022-08", "2022-09",
]


def test_full_year_mmp_and_bill():
    stamps = local_s(2021, 10, 1) + QUARTER_S * np.arange(35040)
    assert stamps[-1] + QUARTER_S == local_s(2022, 10, 1)  # 365 days, DST -4 +4 quarters
    # month of each stamp computed independently of the module, one datetime per stamp
    labels = np.array([datetime.fromtimestamp(s, BRUSSELS).strftime("%Y-%m") for s in stamps])
    load = np.full(stamps.size, 500.0)  # 0.5 kW base load, below every spike
    for label, spike_kw in zip(YEAR_LABELS, YEAR_SPIKES_KW):
        in_month = np.flatnonzero(labels == label)
        load[in_month[in_month.size // 2]] = spike_kw * 1000.0
    meter = TariffMeter(PRICES)
    meter.add_many(stamps, np.zeros(stamps.size), load, np.zeros(stamps.size))

    floored = [max(2.5, s) for s in YEAR_SPIKES_KW]
    assert meter.monthly_peaks_kw == list(zip(YEAR_LABELS, floored))
    assert meter.mmp_kw == pytest.approx(4.25, abs=1e-12)
    assert meter.covered_year_fraction == pytest.approx(1.0, abs=1e-12)
    # offtake: 35028 base quarters * 0.125 kWh + sum(raw spikes) 48.7 kW * 0.25 h
    #        = 4378.5 + 12.175 = 4390.675 kWh
    assert meter.offtake_kwh == pytest.approx(4390.675, abs=1e-8)
    bill = meter.bill()
    # Eq. 2 / Eq. 3 over a whole year: 47.78 * 4.25 = 203.065 EUR, fixed 100 EUR
    assert bill.capacity_eur == pytest.approx(47.78 * 4.25, abs=1e-9)
    assert bill.capacity_eur == pytest.approx(203.065, abs=1e-9)
    assert bill.fixed_tax_eur == pytest.approx(100.0, abs=1e-9)
    # total 0.35 * 4390.675 + 203.065 + 100 = 1536.73625 + 303.065 = 1839.80125 EUR
    assert bill.total_eur == pytest.approx(1839.80125, abs=1e-6)


def test_mmp_window_uses_last_12_of_14_months():
    meter = TariffMeter(PRICES)
    # one quarter per month Oct 2021 .. Nov 2022; the first two months peak high,
    # the last 12 at 3.0 kW -> MMP 3.0 (with all 14: (10 + 9 + 12 * 3) / 14 = 3.93)
    peaks_kw = [10.0, 9.0] + [3.0] * 12
    months = [(2021 + (9 + k) // 12, (9 + k) % 12 + 1) for k in range(14)]
    for (year, month), peak_kw in zip(months, peaks_kw):
        meter.add(local_s(year, month, 15, 19), 0.0, peak_kw * 1000.0, 0.0)
    assert [label for label, _ in meter.monthly_peaks_kw][::13] == ["2021-10", "2022-11"]
    assert len(meter.monthly_peaks_kw) == 14
    assert meter.mmp_kw == pytest.approx(3.0, abs=1e-12)
    # a 2-month window: only Oct and Nov 2022 -> 3.0 ; a 14-month window: 55 / 14
    short = TariffMeter(TariffParams(mmp_window_months=14))
    for (year, month), peak_kw in zip(months, peaks_kw):
        short.add(local_s(year, month, 15, 19), 0.0, peak_kw * 1000.0, 0.0)
    assert short.mmp_kw == pytest.approx(55.0 / 14.0, abs=1e-12)


def test_month_without_intervals_is_not_present():
    meter = TariffMeter(PRICES)
    # one batch: 2 quarters in Oct 2021, none in Nov, 2 in Dec (2976 quarters in Dec)
    stamps = [local_s(2021, 10, 5, 19), local_s(2021, 10, 5, 19, 15),
              local_s(2021, 12, 5, 19), local_s(2021, 12, 5, 19, 15)]
    meter.add_many(stamps, 0.0, [3000.0, 1000.0, 5000.0, 1000.0], 0.0)
    assert meter.monthly_peaks_kw == [("2021-10", 3.0), ("2021-12", 5.0)]
    # MMP over the 2 months present: (3 + 5) / 2 = 4.0 kW
    assert meter.mmp_kw == pytest.approx(4.0, abs=1e-12)
    assert meter.covered_year_fraction == pytest.approx((2 / 2980 + 2 / 2976) / 12, rel=1e-12)


def test_add_one_by_one_equals_add_many():
    rng = np.random.default_rng(7)
    n = 3000  # crosses the Oct/Nov 2021 boundary and the DST change
    stamps = local_s(2021, 10, 20) + QUARTER_S * np.arange(n)
    ewh = rng.choice([0.0, 2400.0], size=n)
    load = rng.uniform(100.0, 6000.0, size=n)
    pv = np.clip(rng.normal(1500.0, 2000.0, size=n), 0.0, None)
    batch, single = TariffMeter(PRICES), TariffMeter(PRICES)
    batch.add_many(stamps, ewh, load, pv)
    for i in range(n):
        single.add(float(stamps[i]), float(ewh[i]), float(load[i]), float(pv[i]))
    for name in (
        "month_peak_kw", "monthly_peaks_kw", "mmp_kw", "offtake_kwh", "injection_kwh",
        "ewh_kwh", "self_consumed_kwh", "self_consumption_ratio", "covered_year_fraction",
    ):
        assert getattr(single, name) == getattr(batch, name), name
    assert single.bill() == batch.bill()
    assert isinstance(batch.bill(), Bill)
    # the split across calls does not matter either
    split = TariffMeter(PRICES)
    split.add_many(stamps[:1234], ewh[:1234], load[:1234], pv[:1234])
    split.add_many(stamps[1234:], ewh[1234:], load[1234:], pv[1234:])
    assert split.bill() == batch.bill()
    assert split.monthly_peaks_kw == batch.monthly_peaks_kw


# --- bad input --------------------------------------------------------------------


def test_stamps_must_strictly_increase():
    meter = TariffMeter(PRICES)
    t0 = local_s(2021, 10, 10)
    with pytest.raises(ValueError, match=r"stamps_s\[2\]"):
        meter.add_many([t0, t0 + 900, t0 + 900], 0.0, 500.0, 0.0)
    meter.add(t0, 0.0, 500.0, 0.0)
    with pytest.raises(ValueError, match=r"stamps_s\[0\].*strictly increasing"):
        meter.add(t0, 0.0, 500.0, 0.0)
    with pytest.raises(ValueError, match=r"stamps_s\[0\]"):
        meter.add_many([t0 - 900, t0 + 900], 0.0, 500.0, 0.0)
    with pytest.raises(ValueError, match="stamps_s"):
        meter.add(float("nan"), 0.0, 500.0, 0.0)
    # rejected batches left no trace: only the one 0.5 kW quarter = 0.125 kWh
    assert meter.offtake_kwh == 0.125
    assert meter.covered_year_fraction == 1 / 2980 / 12


def test_non_finite_power_names_argument_and_index():
    meter = TariffMeter(PRICES)
    t0 = local_s(2021, 10, 10)
    stamps = t0 + QUARTER_S * np.arange(3)
    with pytest.raises(ValueError, match=r"p_load_w\[1\]"):
        meter.add_many(stamps, 0.0, [500.0, np.nan, 500.0], 0.0)
    with pytest.raises(ValueError, match=r"p_pv_w\[2\]"):
        meter.add_many(stamps, 0.0, 500.0, [0.0, 0.0, np.inf])
    with pytest.raises(ValueError, match=r"p_ewh_w\[0\]"):
        meter.add(t0, float("-inf"), 500.0, 0.0)
    with pytest.raises(ValueError, match="p_load_w"):
        meter.add_many(stamps, 0.0, [500.0, 500.0], 0.0)  # wrong length
    assert meter.offtake_kwh == 0.0 and meter.monthly_peaks_kw == []


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"energy_price_eur_per_kwh": -0.1}, "energy_price_eur_per_kwh"),
        ({"capacity_price_eur_per_kw_year": float("nan")}, "capacity_price_eur_per_kw_year"),
        ({"energy_tax_eur_per_kwh": float("inf")}, "energy_tax_eur_per_kwh"),
        ({"fixed_tax_eur_per_year": -1.0}, "fixed_tax_eur_per_year"),
        ({"injection_price_eur_per_kwh": -0.01}, "injection_price_eur_per_kwh"),
        ({"peak_floor_kw": -2.5}, "peak_floor_kw"),
        ({"mmp_window_months": 0}, "mmp_window_months"),
        ({"mmp_window_months": 12.0}, "mmp_window_months"),
        ({"timezone": "Mars/Olympus"}, "timezone"),
        ({"timezone": "../etc/passwd"}, "timezone"),
    ],
)
def test_bad_params_name_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name) as err:
        TariffParams(**kwargs)
    assert repr(next(iter(kwargs.values()))) in str(err.value)


def test_bad_step():
    with pytest.raises(ValueError, match="step_s"):
        TariffMeter(PRICES, step_s=0.0)
