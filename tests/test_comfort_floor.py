"""The comfort floor (control.comfort_floor): its draw estimate against the plant's physics, its
rule, and the trainer and the agent node's controller running it decision for decision alike."""

from datetime import datetime
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from ewh_control.control.comfort_floor import ComfortFloor, FloorParams, tap_litres_drawn
from ewh_control.learning.env import EWHVecEnv, comfort_floor
from ewh_sim.household import HouseholdData
from ewh_sim.tank import TankParams, TwoLayerTank

TANK = TankParams()
TZ = ZoneInfo("Europe/Brussels")


@pytest.mark.parametrize("on", [0, 1])
@pytest.mark.parametrize("draw_l", [0.0, 8.0, 40.0])
def test_the_draw_estimate_recovers_the_plants_tap_litres(on, draw_l):
    """From mu before and after one plant step (the two-layer physics, its own losses per layer),
    the heat balance gives back the tap litres within 0.2 L (the loss is taken at mean mu)."""
    tank = TwoLayerTank(TANK, n=1, t_init_c=52.0)
    before = tank.t_mean_c
    tank.step(on, draw_l)
    assert tap_litres_drawn(before, tank.t_mean_c, on, TANK)[0] == pytest.approx(draw_l, abs=0.2)


def test_the_draw_estimate_by_hand():
    """200 L tank, no element: a 1 K fall of mu beyond the loss is 200 x 0.988 x 4181 J, i.e.
    200 / 30 L at the tap (40 C from 10 C inlet water)."""
    ua = TANK.ua_top_w_per_k + TANK.ua_bottom_w_per_k
    loss_k = ua * (50.0 - TANK.ambient_c) * TANK.step_s / (200 * 0.988 * 4181.0)
    got = tap_litres_drawn(np.array([50.5 + loss_k / 2]), np.array([49.5 - loss_k / 2]), 0, TANK)
    assert got[0] == pytest.approx(200.0 / 30.0, rel=1e-3)


def _floor(params=FloorParams(raise_c=5.0, draw_l=20.0), missing=()):
    """A floor that saw, a day ago, 30 L drawn at steps 4 and 5 (mu falling 4.5 K) and nothing else;
    the readings of the steps in `missing` never came."""
    floor = ComfortFloor(2, params, TANK)
    mu = 50.0
    per_litre_k = 30.0 / 200.0  # tap litre at 40 C from 10 C, over a 200 L tank
    for k in range(100):
        loss = (TANK.ua_top_w_per_k + TANK.ua_bottom_w_per_k) * (mu - TANK.ambient_c) * TANK.step_s \
            / (200 * 0.988 * 4181.0)
        if k not in missing:
            floor.observe(k, np.full(2, mu), np.zeros(2))
        mu -= loss + (15.0 * per_litre_k if k in (4, 5) else 0.0)
    floor.observe(100, np.full(2, mu), np.zeros(2))  # step 100: the coming hour holds yesterday's 4, 5
    return floor


def test_the_floor_heats_below_the_raised_floor_before_yesterdays_draw():
    floor = _floor()
    np.testing.assert_allclose(floor.expected_l(), 30.0, atol=0.1)
    np.testing.assert_array_equal(floor.u([47.0, 50.1], 45.0, [0.0, 0.0]), [1, 0])
    guarded = _floor(FloorParams(raise_c=5.0, draw_l=20.0, guard_kw=2.0))
    np.testing.assert_array_equal(guarded.u([47.0, 47.0], 45.0, [1999.0, 2001.0]), [1, 0])
    assert not _floor(FloorParams(raise_c=5.0, draw_l=31.0)).u([47.0, 47.0], 45.0, [0, 0]).any()
    assert not _floor(FloorParams(raise_c=0.0)).u([40.0, 40.0], 45.0, [0, 0]).any()  # off


def test_a_gap_in_the_readings_counts_as_no_draw_and_keeps_the_clock():
    # step 6's reading missing: step 5's draw is unknown (no draw), step 4's still counts
    np.testing.assert_allclose(_floor(missing=(6,)).expected_l(), 15.0, atol=0.1)
    floor = _floor()
    floor.observe(101, floor.last_mu_c, np.zeros(2))
    np.testing.assert_allclose(floor.expected_l(), 15.0, atol=0.1)  # steps 5..8 a day ago
    floor.observe(200, floor.last_mu_c, np.zeros(2))  # a day later: yesterday's steps were not seen
    assert floor.expected_l().tolist() == [0.0, 0.0]


def test_the_env_runs_the_floor_from_the_tanks_own_readings():
    """The env's floor sees only mu: a 30 L draw at 01:00 yesterday calls for heat at 01:00 today."""
    n = 2 * 96
    draw = np.zeros(n)
    draw[[4, 5]] = 15.0
    start = datetime(2022, 1, 10, tzinfo=TZ).timestamp()
    house = HouseholdData("h", start, np.zeros(n), np.zeros(n), draw)
    env = EWHVecEnv([house] * 2, floor=FloorParams(raise_c=5.0, draw_l=20.0))
    off = EWHVecEnv([house] * 2)
    for _ in range(100):
        env.step(np.zeros(2))
        off.step(np.zeros(2))
    env.tank.t_bottom_c[:] = env.tank.t_top_c[:] = [47.0, 50.1]
    np.testing.assert_array_equal(comfort_floor(env), [1, 0])
    assert not comfort_floor(off).any()
    saved = env.get_state()
    env.reset()
    assert not comfort_floor(env).any()
    env.set_state(saved)
    np.testing.assert_array_equal(comfort_floor(env), [1, 0])
