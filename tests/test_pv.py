"""PV generator: TRY parsing, time mapping, annual yield, night, inverter limit, cloud transients."""

from datetime import datetime, timezone
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from ewh_sim.pv import _try_row, pv_power_w, read_try, specific_yield_kwh_per_kwp, try_path

BRUSSELS = ZoneInfo("Europe/Brussels")
START = datetime(2021, 10, 1, tzinfo=BRUSSELS)


@pytest.fixture(scope="module")
def year():
    return pv_power_w(START, 365, kwp=1.0, seed=5)


@pytest.fixture(scope="module")
def smooth_year():
    return pv_power_w(START, 365, kwp=1.0, variability=False)


def test_try_file_parses_with_essen_irradiance():
    w = read_try()
    assert w["b_w_m2"].size == 8760
    ghi_kwh_m2 = (w["b_w_m2"] + w["d_w_m2"]).sum() / 1000
    assert 900 < ghi_kwh_m2 < 1000  # ~960 kWh/m2 measured in the data notes


def test_corrupt_try_row_names_file_row_and_field(tmp_path):
    lines = try_path().read_text(encoding="utf-8").splitlines()
    first = lines.index("***") + 1
    fields = lines[first + 9].split()
    fields[4] = "7"  # the tenth hour claims to be hour 7
    lines[first + 9] = " ".join(fields)
    bad = tmp_path / "TRY_bad.dat"
    bad.write_text("\n".join(lines), encoding="utf-8")
    with pytest.raises(ValueError, match=r"TRY_bad.dat: data row 10 field hour is 7"):
        read_try(bad)


def _utc(*args):
    return datetime(*args, tzinfo=timezone.utc).timestamp()


def test_weather_is_looked_up_on_the_cet_clock_and_29_february_repeats_28():
    # 10:00-10:15 UTC is 11:07 CET at mid-quarter, inside TRY hour HH=11 of that date (row = doy*24 + 10).
    assert _try_row(np.array([_utc(2022, 7, 1, 10, 7, 30)]))[0] == 181 * 24 + 10
    assert _try_row(np.array([_utc(2022, 1, 1, 10, 7, 30)]))[0] == 10
    leap = _try_row(np.array([_utc(2024, 2, 29, 11, 7, 30)]))[0]
    assert leap == _try_row(np.array([_utc(2023, 2, 28, 11, 7, 30)]))[0] == 58 * 24 + 11
    assert _try_row(np.array([_utc(2024, 3, 1, 11, 7, 30)]))[0] == 59 * 24 + 11


def test_annual_yield_per_kwp_is_plausible_for_essen(year, smooth_year):
    specific = specific_yield_kwh_per_kwp(year, 1.0)
    assert 750 <= specific <= 950
    # Sub-hourly variability moves energy between quarters, it does not create or lose much.
    assert specific == pytest.approx(specific_yield_kwh_per_kwp(smooth_year, 1.0), rel=0.03)


def test_zero_at_night(year):
    by_day = year.reshape(365, 96)  # 1 Oct local midnight start; night = first 4 h of each day
    assert (by_day[:, :16] == 0).all()
    assert (year >= 0).all()


def test_summer_beats_winter_and_output_respects_the_inverter(year):
    by_day = year.reshape(365, 96).sum(axis=1)
    assert by_day[270:300].sum() > 4 * by_day[70:100].sum()  # late June-July vs December
    clipped = pv_power_w(START, 30, kwp=1.0, inverter_w=600.0, seed=5)
    assert clipped.max() == pytest.approx(600.0)


def test_quarter_hour_drops_present(year, smooth_year):
    big_drop = 0.3 * 1000  # a fall of 30 % of kWp from one quarter to the next
    n_var = int((np.diff(year) < -big_drop).sum())
    n_smooth = int((np.diff(smooth_year) < -big_drop).sum())
    assert n_var > 200 and n_var > 5 * n_smooth
    assert year.max() > 1.1 * smooth_year.max() or year.max() > 0.8 * 1000


def test_same_seed_identical_other_seed_different(year):
    again = pv_power_w(START, 365, kwp=1.0, seed=5)
    np.testing.assert_array_equal(again, year)
    assert not np.array_equal(pv_power_w(START, 365, kwp=1.0, seed=6), year)


@pytest.mark.parametrize("kwargs, needle", [
    ({"kwp": 0.0}, "kwp"), ({"tilt_deg": 95.0}, "tilt_deg"), ({"losses": 1.0}, "losses"),
    ({"inverter_w": -1.0}, "inverter_w"), ({"days": 0}, "days"),
])
def test_bad_parameters_are_named(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        pv_power_w(START, **{"days": 1, **kwargs})


def test_naive_or_unaligned_start_is_rejected():
    with pytest.raises(ValueError, match="start"):
        pv_power_w(datetime(2021, 10, 1), 1)
    with pytest.raises(ValueError, match="quarter hour"):
        pv_power_w(datetime(2021, 10, 1, 0, 5, tzinfo=BRUSSELS), 1)
