"""PV forecast features F_E (Eq. 8) and F_P (Eq. 9) against hand calculations."""

from datetime import datetime
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from ewh_sim.datasets import builtin_house, clear_sky_pv_w
from ewh_sim.forecast import daily_features, house_forecast_features, pv_forecast_features
from ewh_sim.household import HouseholdData
from ewh_sim.load import local_day_index

BRUSSELS = ZoneInfo("Europe/Brussels")


@pytest.fixture
def two_days():
    """Day 0: four quarters at 1,000 W. Day 1: eight quarters at 500 W and one at 2,000 W."""
    pv = np.zeros(192)
    pv[40:44] = 1000.0
    pv[96 + 40:96 + 48] = 500.0
    pv[96 + 50] = 2000.0
    day = np.repeat([7, 8], 96)
    return pv, day


def test_daily_features_by_hand(two_days):
    pv, day = two_days
    days, f_e, f_p = daily_features(pv, day, inverter_w=2000.0)
    np.testing.assert_array_equal(days, [7, 8])
    # Eq. 8: E_day / (96/2 * 900 s * 2000 W) = E_day / 86.4 MJ
    assert f_e[0] == pytest.approx(4 * 1000 * 900 / 86.4e6)  # 0.041667
    assert f_e[1] == pytest.approx((8 * 500 + 2000) * 900 / 86.4e6)  # 0.0625
    np.testing.assert_array_equal(f_p, [1000.0, 2000.0])  # Eq. 9: peak quarter power


def test_a_whole_day_at_the_inverter_limit_gives_f_e_2():
    f_e = daily_features(np.full(96, 3000.0), np.zeros(96, int), 3000.0)[1]
    assert f_e[0] == pytest.approx(2.0)


def test_perfect_broadcasts_each_day_to_its_steps(two_days):
    pv, day = two_days
    f_e, f_p = pv_forecast_features(pv, day, 2000.0)
    assert f_e.shape == f_p.shape == (192,)
    np.testing.assert_allclose(f_e[:96], 0.0416666666667)
    np.testing.assert_allclose(f_e[96:], 0.0625)
    np.testing.assert_array_equal(f_p[:96], 1000.0)
    np.testing.assert_array_equal(f_p[96:], 2000.0)


def test_persistence_uses_yesterday_and_the_first_day_keeps_its_own(two_days):
    pv, day = two_days
    f_e, f_p = pv_forecast_features(pv, day, 2000.0, method="persistence")
    np.testing.assert_allclose(f_e, 0.0416666666667)
    np.testing.assert_array_equal(f_p, 1000.0)


def test_clearsky_uses_the_given_clear_sky_series(two_days):
    pv, day = two_days
    clear = np.where(pv > 0, 1500.0, 0.0)
    f_e, f_p = pv_forecast_features(pv, day, 2000.0, method="clearsky", clear_sky_w=clear)
    assert f_e[0] == pytest.approx(4 * 1500 * 900 / 86.4e6)
    assert f_p[100] == 1500.0
    with pytest.raises(ValueError, match="clear_sky_w"):
        pv_forecast_features(pv, day, 2000.0, method="clearsky")


@pytest.mark.parametrize("kwargs, needle", [
    ({"method": "oracle"}, "method"), ({"inverter_w": 0.0}, "inverter_w"),
    ({"local_day": np.repeat([8, 7], 96)}, "non-decreasing"), ({"pv_w": np.zeros(5)}, "shapes"),
])
def test_bad_input_is_named(two_days, kwargs, needle):
    pv, day = two_days
    args = {"pv_w": pv, "local_day": day, "inverter_w": 2000.0, **kwargs}
    with pytest.raises(ValueError, match=needle):
        pv_forecast_features(**args)


@pytest.mark.parametrize("day, quarters", [((2022, 3, 27), 92), ((2022, 10, 30), 100)])
def test_dst_days_are_one_local_day_of_92_or_100_quarters(day, quarters):
    start = datetime(*day, tzinfo=BRUSSELS)
    n = 2 * 96  # two UTC-uniform days
    pv = np.arange(n, dtype=float)  # strictly increasing: each local day's peak is its last step
    house = HouseholdData("t", start.timestamp(), pv, np.ones(n), np.zeros(n), inverter_w=1000.0)
    f_e, f_p = house_forecast_features(house)
    counts = np.bincount(local_day_index(start.timestamp(), n) - local_day_index(start.timestamp(), 1)[0])
    assert counts[0] == quarters
    assert f_p[0] == f_p[quarters - 1] == quarters - 1
    assert f_p[quarters] == min(quarters + 95, n - 1)  # the next local day, cut at the series end
    assert f_e[0] == pytest.approx(pv[:quarters].sum() / (48 * 1000.0))


def test_shipped_house_features_are_in_range():
    house = builtin_house("house1", days=30)
    f_e, f_p = house_forecast_features(house)
    assert 0 < f_e.min() and f_e.max() <= 2.0
    assert f_p.max() <= house.inverter_w
    f_e_p, _ = house_forecast_features(house, "persistence")
    np.testing.assert_array_equal(f_e_p[96:], f_e[:-96])  # October: no DST change in the window


def test_clearsky_forecast_bounds_the_measured_days_of_a_shipped_house():
    house = builtin_house("house1", days=30)
    clear = clear_sky_pv_w("house1", days=30)
    f_e, _ = house_forecast_features(house)
    f_e_clear, f_p_clear = house_forecast_features(house, "clearsky", clear)
    assert (f_e_clear >= 0.97 * f_e).all()  # cloudless days yield (almost) the most
    assert f_p_clear.max() <= house.inverter_w
