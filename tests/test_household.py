"""Tests for the built-in household data: shape, determinism, plausibility, validation."""

from datetime import datetime, timezone
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from ewh_sim.datasets import BUILTIN_HOUSES, builtin_house
from ewh_sim.household import STEP_S, HouseholdData, default_house

BRUSSELS = ZoneInfo("Europe/Brussels")


@pytest.fixture(scope="module")
def year():
    return default_house()


@pytest.fixture(scope="module")
def local_clock(year):
    """Local datetime of each step's start, computed independently of the module."""
    return [datetime.fromtimestamp(year.stamp_s(k), BRUSSELS) for k in range(len(year))]


@pytest.fixture(scope="module")
def local_hour(local_clock):
    return np.array([t.hour + t.minute / 60 for t in local_clock])


def _record(**overrides):
    fields = dict(
        name="t", start_s=0.0, pv_w=[0.0, 1.0, 2.0], load_w=[3.0, 4.0, 5.0], draw_l=[0.0, 0.0, 6.0]
    )
    fields.update(overrides)
    return HouseholdData(**fields)


# --- determinism and shape ---------------------------------------------------------------


def test_same_seed_gives_identical_arrays(year):
    again = default_house()
    for field in ("pv_w", "load_w", "draw_l"):
        np.testing.assert_array_equal(getattr(again, field), getattr(year, field))


def test_other_seed_gives_different_arrays(year):
    other = default_house(seed=1)
    for field in ("pv_w", "load_w", "draw_l"):
        assert not np.array_equal(getattr(other, field), getattr(year, field)), field


def test_generation_leaves_global_random_state_alone():
    np.random.seed(123)
    expected = np.random.random()
    np.random.seed(123)
    default_house(days=2)
    assert np.random.random() == expected


def test_year_is_35040_steps_from_default_start(year):
    assert len(year) == 35040
    assert year.step_s == STEP_S
    assert year.start_s == datetime(2021, 10, 1, tzinfo=BRUSSELS).timestamp()
    assert year.name == "default"


@pytest.mark.parametrize("day", [(2022, 3, 27), (2021, 10, 31)])
def test_dst_day_is_still_96_uniform_utc_steps(day):
    start = datetime(*day, tzinfo=BRUSSELS)
    house = default_house(start=start, days=1)
    assert len(house) == 96
    assert house.stamp_s(0) == start.timestamp()
    assert house.stamp_s(96) - house.stamp_s(0) == 86400


def test_arrays_are_float64_non_negative_and_read_only(year):
    for field in ("pv_w", "load_w", "draw_l"):
        arr = getattr(year, field)
        assert arr.dtype == np.float64 and arr.ndim == 1
        assert (arr >= 0).all(), field
        with pytest.raises(ValueError):
            arr[0] = 1.0


# --- plausibility against Table 1 of the paper ---------------------------------------------


def test_annual_totals_match_the_paper_training_data(year):
    s = year.summary()
    assert s["days"] == 365
    assert 3700 <= s["pv_kwh"] <= 3900
    assert 3600 <= s["load_kwh"] <= 4000
    assert abs(s["draw_l_per_day"] - 190) <= 0.05 * 190
    assert 3.0 <= s["load_peak_kw"] <= 10.0


def test_pv_is_zero_at_local_midnight(year, local_clock):
    midnight = [k for k, t in enumerate(local_clock) if t.hour == 0 and t.minute == 0]
    assert len(midnight) == 365
    assert (year.pv_w[midnight] == 0).all()


@pytest.mark.parametrize(
    "month, noon_h",
    # Solar noon at 4.4 E is ~11:42 UTC (equation of time moves it by a quarter hour at most).
    [(1, 12.7), (7, 13.7)],  # CET in January, CEST in July
)
def test_pv_peaks_near_local_solar_noon(year, local_clock, local_hour, month, noon_h):
    in_month = np.array([t.month == month for t in local_clock])
    quarter = np.round(local_hour[in_month] * 4).astype(int)
    profile = np.bincount(quarter, weights=year.pv_w[in_month], minlength=96)
    assert abs(profile.argmax() / 4 - noon_h) <= 0.75


def test_pv_has_more_energy_in_summer_and_varies_with_clouds(year, local_clock):
    months = np.array([t.month for t in local_clock])
    days = year.pv_w.reshape(-1, 96).sum(axis=1) * STEP_S / 3.6e6
    assert year.pv_w[months == 6].sum() > 3 * year.pv_w[months == 12].sum()
    summer_days = days[months.reshape(-1, 96)[:, 0] == 6]
    assert summer_days.max() > 2 * summer_days.min()
    assert year.pv_w.max() < 4000


def test_load_has_quarter_hour_peaks_above_2kw_on_many_days(year):
    daily_peak_w = year.load_w.reshape(-1, 96).max(axis=1)
    assert (daily_peak_w > 2000).sum() >= 200
    # Spiky, not a high plateau: a typical quarter is a few hundred watts.
    assert np.median(year.load_w) < 500
    assert year.load_w.min() > 50


def test_draws_cluster_in_local_morning_and_evening(year, local_hour):
    draw = year.draw_l
    morning = (local_hour >= 6.5) & (local_hour < 8.0)
    evening = (local_hour >= 18.0) & (local_hour < 22.0)
    night = (local_hour < 6.5) | (local_hour >= 22.0)
    assert draw[night].sum() == 0  # would fail if clock windows ignored daylight saving
    assert draw[morning | evening].sum() > 0.8 * draw.sum()
    daytime = ~(morning | evening | night)
    assert 0 < draw[daytime].sum() < 0.2 * draw.sum()
    assert draw.max() < 300


def test_more_hot_water_on_weekends(year, local_clock):
    weekend = np.array([t.weekday() >= 5 for t in local_clock])
    weekend_l_per_day = year.draw_l[weekend].sum() / (weekend.sum() / 96)
    weekday_l_per_day = year.draw_l[~weekend].sum() / ((~weekend).sum() / 96)
    assert weekend_l_per_day > 1.1 * weekday_l_per_day


# --- HouseholdData behaviour ------------------------------------------------------------


def test_window_slices_values_and_stamps(year):
    part = year.window(96, 192)
    assert len(part) == 192
    assert part.start_s == year.stamp_s(96) == year.start_s + 96 * STEP_S
    assert part.stamp_s(1) == year.stamp_s(97)
    np.testing.assert_array_equal(part.load_w, year.load_w[96:288])
    np.testing.assert_array_equal(part.pv_w, year.pv_w[96:288])
    np.testing.assert_array_equal(part.draw_l, year.draw_l[96:288])
    assert len(year.window(len(year) - 1, 1)) == 1


@pytest.mark.parametrize("first, n", [(-1, 10), (0, 0), (35000, 41), (35040, 1)])
def test_window_out_of_range_raises(year, first, n):
    with pytest.raises(ValueError, match="window"):
        year.window(first, n)


@pytest.mark.parametrize("k", [-1, 35041])
def test_stamp_out_of_range_raises(year, k):
    with pytest.raises(ValueError, match="step"):
        year.stamp_s(k)


def test_summary_of_a_small_record():
    rec = _record(step_s=3600.0, pv_w=[1000.0, 0.0, 0.0], load_w=[500.0, 2500.0, 0.0])
    s = rec.summary()
    assert s.keys() == {"days", "pv_kwh", "load_kwh", "draw_l_per_day", "load_peak_kw"}
    assert s["days"] == pytest.approx(3 / 24)
    assert s["pv_kwh"] == pytest.approx(1.0)
    assert s["load_kwh"] == pytest.approx(3.0)
    assert s["draw_l_per_day"] == pytest.approx(6.0 * 8)
    assert s["load_peak_kw"] == pytest.approx(2.5)


def test_record_copies_caller_arrays():
    source = np.array([1.0, 2.0, 3.0])
    rec = _record(pv_w=source)
    source[0] = 99.0
    assert rec.pv_w[0] == 1.0


@pytest.mark.parametrize(
    "field, value, needle",
    [
        ("load_w", [3.0, -4.0, 5.0], "load_w is negative at index 1"),
        ("draw_l", [0.0, 0.0, float("nan")], "draw_l is not finite at index 2"),
        ("pv_w", [0.0, float("inf"), 0.0], "pv_w is not finite at index 1"),
        ("draw_l", [0.0, 1.0], "draw_l has 2 steps"),
        ("load_w", [[1.0, 2.0, 3.0]], "load_w must be 1-D"),
        ("pv_w", [], "pv_w is empty"),
        ("step_s", 0.0, "step_s"),
        ("start_s", float("nan"), "start_s"),
    ],
)
def test_bad_record_input_names_the_field(field, value, needle):
    with pytest.raises(ValueError, match=needle):
        _record(**{field: value})


def test_naive_start_is_rejected():
    with pytest.raises(ValueError, match="start"):
        default_house(start=datetime(2021, 10, 1))


@pytest.mark.parametrize("days", [0, -3, 1.5])
def test_bad_days_is_rejected(days):
    with pytest.raises(ValueError, match="days"):
        default_house(days=days)


def test_utc_start_is_accepted():
    start = datetime(2022, 1, 1, 12, tzinfo=timezone.utc)
    assert default_house(start=start, days=1).start_s == start.timestamp()


def test_builtin_house_by_name():
    assert "default" in BUILTIN_HOUSES
    by_name = builtin_house("default", days=2, seed=3)
    np.testing.assert_array_equal(by_name.load_w, default_house(days=2, seed=3).load_w)
    assert len(builtin_house("default", days=None)) == 365 * 96


def test_default_house_records_its_inverter_limit(year):
    assert year.inverter_w == 4000.0
    assert year.window(10, 5).inverter_w == 4000.0
    with pytest.raises(ValueError, match="inverter_w"):
        _record(inverter_w=0.0)


def test_unknown_builtin_house_lists_known_names():
    with pytest.raises(ValueError, match="nope.*default"):
        builtin_house("nope")
