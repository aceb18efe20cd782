"""Reward (Eq. 4) and state (Eq. 7) against hand calculations."""

from datetime import datetime
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from ewh_control.learning.mdp import STATE_FIELDS, quarter_of_day, reward_kw, state


@pytest.mark.parametrize("p_ewh, p_load, p_pv, expected", [
    (0.0, 5000.0, 0.0, 0.0),                  # EWH off: no reward, whatever the peak
    (2400.0, 500.0, 0.0, -0.4),               # P_net 2.9 kW: 2.5 - 2.9 = -0.4, no PV
    (2400.0, 0.0, 0.0, 0.0),                  # P_net 2.4 kW below P^c: 0
    (2400.0, 500.0, 1500.0, 1.0),             # P_net 1.4 kW; P_sc = min(1.0, 2.4) = 1.0
    (2400.0, 300.0, 4000.0, 2.4),             # injection: P_sc = min(3.7, 2.4) = 2.4
    (2400.0, 3000.0, 1000.0, -1.9 + 0.0),     # P_net 4.4: 2.5 - 4.4 = -1.9; no PV surplus
])
def test_reward_eq4_by_hand(p_ewh, p_load, p_pv, expected):
    assert reward_kw(p_ewh, p_load, p_pv) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("p_ewh, p_load, p_pv, expected", [
    (0.0, 500.0, 0.0, 0.0),                   # EWH off: nothing to price
    (2400.0, 0.0, 0.0, 0.0 - 2.4),            # a night's heating: 2.4 kW from the grid
    (2400.0, 500.0, 1700.0, 1.2 - 1.2),       # half on PV (P_sc 1.2 kW), half from the grid
    (2400.0, 300.0, 4000.0, 2.4 - 0.0),       # all on PV: Eq. 4 unchanged
    (2400.0, 3000.0, 1000.0, -1.9 - 2.4),     # P_net 4.4 kW above P^c, no PV surplus
])
def test_reward_with_grid_weight_prices_the_ewh_offtake_by_hand(p_ewh, p_load, p_pv, expected):
    assert reward_kw(p_ewh, p_load, p_pv, grid_weight=1.0) == pytest.approx(expected, abs=1e-12)
    eq4 = reward_kw(p_ewh, p_load, p_pv)
    assert reward_kw(p_ewh, p_load, p_pv, grid_weight=0.5) == pytest.approx(0.5 * (eq4 + expected), abs=1e-12)


def test_reward_is_vectorised():
    r = reward_kw([0.0, 2400.0], [500.0, 500.0], [0.0, 0.0])
    np.testing.assert_allclose(r, [0.0, -0.4])


def test_quarter_of_day_follows_the_local_clock_on_dst_days():
    tz = ZoneInfo("Europe/Brussels")
    spring = datetime(2022, 3, 27, tzinfo=tz).timestamp()
    spring_end = datetime(2022, 3, 28, tzinfo=tz).timestamp()
    q = quarter_of_day(np.arange(spring, spring_end, 900))
    assert len(q) == 92 and 8 not in q and q[8] == 12          # 02:00-03:00 does not exist
    autumn = datetime(2022, 10, 30, tzinfo=tz).timestamp()
    autumn_end = datetime(2022, 10, 31, tzinfo=tz).timestamp()
    q = quarter_of_day(np.arange(autumn, autumn_end, 900))
    assert len(q) == 100 and list(q[8:16]) == [8, 9, 10, 11, 8, 9, 10, 11]  # 02:00-03:00 twice
    assert quarter_of_day(datetime(2022, 1, 10, 13, 44, tzinfo=tz).timestamp())[0] == 54


def test_state_eq7_layout_and_values():
    x = state(mu_history_c=[[50.0, 49.0, 48.0, 47.0], [46.0, 46.0, 46.0, 46.0]],
              t_backup_c=[48.0, 45.5], t_min_c=45.0, f_e=[0.5, 0.1], pv_w=[2000.0, 0.0],
              f_p_w=[4000.0, 0.0], quarter=[24, 72])
    assert x.shape == (2, len(STATE_FIELDS))
    row = dict(zip(STATE_FIELDS, x[0]))
    assert row["mu_t3"] == 47.0 and row["tb_minus_tmin"] == 3.0 and row["pv_over_f_p"] == 0.5
    assert row["t_cos"] == pytest.approx(0.0, abs=1e-12) and row["t_sin"] == pytest.approx(1.0)
    assert x[1, STATE_FIELDS.index("pv_over_f_p")] == 0.0      # a day without PV
    with pytest.raises(ValueError, match="mu_history_c"):
        state([[50.0, 49.0]], 48.0, 45.0, 0.5, 0.0, 1.0, 0)
