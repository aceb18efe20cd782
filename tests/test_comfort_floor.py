"""The comfort floor (control.comfort_floor): its draw estimate against the plant's physics, its
rule, and the trainer and the agent node's controller running it decision for decision alike."""

from datetime import datetime
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from ewh_control.control.comfort_floor import ComfortFloor, FloorParams, tap_litres_drawn
from ewh_control.learning.env import EWHVecEnv, comfort_floor
from ewh_sim.comfort import ComfortBand, backup_action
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


def _peak_floor(net_kw_now: float, month_now: int = 0):
    """A peak_hours=2 floor that saw, a day ago, 3 kW of net load at steps 14-15 (the hours ahead
    of step 105 hold yesterday's 10..16) and 0.2 kW elsewhere, the element always off, all in month 0."""
    floor = ComfortFloor(1, FloorParams(raise_c=5.0, draw_l=1e9, peak_hours=2), TANK)
    for k in range(105):
        floor.observe(k, [60.0], [0], [3000.0 if k in (14, 15) else 200.0], 0)
    floor.observe(105, [60.0], [0], [net_kw_now * 1000.0], month_now)
    return floor


def test_the_floor_heats_ahead_of_yesterdays_peak_hours_by_hand():
    """3 kW + the 2.4 kW element = 5.4 kW tops the month's peak so far (yesterday's 3 kW, above
    the 2.5 kW floor of Eq. 1): heat now, below T_min + raise, while heating now (0.05 + 2.4 kW)
    stays within it; not where heating now itself would top it (0.7 + 2.4 kW), nor above T_min + raise."""
    assert _peak_floor(0.05).peak_ahead_w()[0] == pytest.approx(3000.0)
    assert _peak_floor(0.05).u([47.0], 45.0, [50.0]).tolist() == [1]
    assert _peak_floor(0.05).u([50.1], 45.0, [50.0]).tolist() == [0]
    assert _peak_floor(0.05).month_peak_w[0] == pytest.approx(3000.0)
    assert _peak_floor(0.7).u([47.0], 45.0, [700.0]).tolist() == [0]


def test_the_peak_floors_month_peak_is_the_agents_own_and_restarts_each_month():
    """A step of 4 kW with the element on (6.4 kW) raises the month's peak above yesterday's 5.4 kW:
    no more heating ahead of it, until the next month starts from the floor again."""
    floor = _peak_floor(0.05)
    floor.observe(106, [60.0], [1], [50.0], 0)  # step 105 ran with u = 1 at 0.05 kW: 2.45 kW
    assert floor.month_peak_w[0] == pytest.approx(3000.0) and floor.u([47.0], 45.0, [50.0]).tolist() == [1]
    floor.net_w[0, 106 % 96] = 4000.0  # step 106 had 4 kW
    floor.observe(107, [60.0], [1], [50.0], 0)
    assert floor.month_peak_w[0] == pytest.approx(6400.0)
    assert floor.u([47.0], 45.0, [50.0]).tolist() == [0]
    saved = floor.get_state()
    floor.observe(108, [60.0], [0], [50.0], 1)  # a new month
    assert floor.month_peak_w[0] == 0.0 and floor.u([47.0], 45.0, [50.0]).tolist() == [1]
    floor.set_state(saved)
    assert floor.month_peak_w[0] == pytest.approx(6400.0)
    with pytest.raises(ValueError, match="net load"):
        floor.observe(109, [60.0], [0])


def test_with_peak_volume_margin_the_floor_heats_ahead_of_a_peak_only_for_the_draws_within_it():
    """Yesterday's 3 kW peak at steps 14-15 (the hours ahead of step 105); house 0 drew 40 L in
    those hours, house 1 nothing. Read now at mu 50 C, T_b 47 C (top 56 C): 40 L drawn would take
    T_b under T_min (the premise, on the plant's own model), so the backup H would heat on the
    peak: house 0 heats now; house 1's tank rides through on T_b 47 C and does not, where the
    5 K raise of the peak trigger heats both."""
    def floor(peak_volume_margin_c: float) -> ComfortFloor:
        f = ComfortFloor(2, FloorParams(raise_c=5.0, draw_l=1e9, peak_hours=2,
                                        peak_volume_margin_c=peak_volume_margin_c), TANK)
        mu = np.full(2, 60.0)
        for k in range(105):
            f.observe(k, mu, [0, 0], [3000.0 if k in (14, 15) else 200.0] * 2, 0)
            loss_k = (TANK.ua_top_w_per_k + TANK.ua_bottom_w_per_k) * (mu - TANK.ambient_c) * TANK.step_s \
                / (200 * 0.988 * 4181.0)
            mu = mu - loss_k - (np.array([20.0, 0.0]) * 30.0 / 200.0 if k in (14, 15) else 0.0)
        f.observe(105, [50.0, 50.0], [0, 0], [50.0, 50.0], 0)
        return f

    np.testing.assert_allclose(floor(0.0).window_l(), [40.0, 0.0], atol=0.1)
    model = TwoLayerTank(TANK, n=2)
    model.t_bottom_c, model.t_top_c = np.full(2, 47.0), np.full(2, 56.0)
    model.step(np.zeros(2, dtype=np.int8), np.array([40.0, 0.0]))
    assert model.t_bottom_c[0] < 45.0 < model.t_bottom_c[1]   # the premise
    t_b = np.full(2, 47.0)
    assert floor(0.0).u(t_b, 45.0, [50.0, 50.0]).tolist() == [1, 0]
    assert floor(-1.0).u(t_b, 45.0, [50.0, 50.0]).tolist() == [1, 1]
    with pytest.raises(ValueError, match="peak_volume_margin_c needs peak_hours"):
        ComfortFloor(1, FloorParams(raise_c=5.0, peak_volume_margin_c=0.0), TANK)


def test_the_floor_heats_ahead_of_the_backup_where_that_tops_no_peak():
    """preempt_c 2 K, a day ago 0.05 kW all day (no peak ahead: 2.45 kW with the element stays under
    the month's peak so far, Eq. 1's 2.5 kW floor): at T_b 46.5 C (under 45 + 2) heat now at 0.05 kW
    of net load, not at 0.2 kW (2.6 kW would top the peak), nor at T_b 47.5 C; without preempt_c none."""
    def floor(preempt_c: float, net_w: float) -> ComfortFloor:
        f = ComfortFloor(1, FloorParams(raise_c=5.0, draw_l=1e9, peak_hours=2, preempt_c=preempt_c), TANK)
        for k in range(105):
            f.observe(k, [60.0], [0], [50.0], 0)
        f.observe(105, [60.0], [0], [net_w], 0)
        return f

    assert floor(2.0, 50.0).u([46.5], 45.0, [50.0]).tolist() == [1]
    assert floor(2.0, 200.0).u([46.5], 45.0, [200.0]).tolist() == [0]
    assert floor(2.0, 50.0).u([47.5], 45.0, [50.0]).tolist() == [0]
    assert floor(0.0, 50.0).u([46.5], 45.0, [50.0]).tolist() == [0]
    with pytest.raises(ValueError, match="preempt_c needs peak_hours"):
        ComfortFloor(1, FloorParams(raise_c=5.0, preempt_c=2.0), TANK)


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


def _observe_draws(floor: ComfortFloor, drawn: dict[int, float], steps: int) -> None:
    """Readings of mu for steps 0 .. steps of 200 L tanks, element off, losing heat as the tank
    does and 0.15 K per tap litre of `drawn` (step -> L, one figure or one per house)."""
    per_litre_k = 30.0 / 200.0
    n = floor.drawn_l.shape[0]
    mu, off = np.full(n, 55.0), np.zeros(n)
    for k in range(steps):
        floor.observe(k, mu, off)
        loss = (TANK.ua_top_w_per_k + TANK.ua_bottom_w_per_k) * (mu - TANK.ambient_c) * TANK.step_s \
            / (200 * 0.988 * 4181.0)
        mu = mu - loss - np.asarray(drawn.get(k, 0.0)) * per_litre_k
    floor.observe(steps, mu, off)


def test_over_several_days_the_forecast_is_the_hours_mean_draw():
    """draw_days 3: 30 L at step 4-5 two days ago, 12 L at step 6 a day ago (estimated from mu),
    nothing three days ago: the hour from step 4 of today expects (30 + 12 + 0) / 3 L."""
    floor = ComfortFloor(1, FloorParams(raise_c=5.0, draw_l=13.5, draw_days=3), TANK)
    _observe_draws(floor, {96 + 4: 15.0, 96 + 5: 15.0, 192 + 6: 12.0}, 3 * 96 + 4)
    np.testing.assert_allclose(floor.expected_l(), [42.0 / 3], atol=0.05)
    assert floor.u([47.0], 45.0, [0.0]).tolist() == [1]
    assert ComfortFloor(1, FloorParams(raise_c=5.0, draw_l=13.5), TANK).expected_l().tolist() == [0.0]
    with pytest.raises(ValueError, match="draw_days must be >= 1"):
        ComfortFloor(1, FloorParams(raise_c=5.0, draw_days=0), TANK)


def test_with_day_ago_a_draw_of_yesterday_calls_for_the_floor_beside_the_weeks_mean():
    """draw_days 7: 24 L in the coming hour a day ago only (mean 24 / 7 L, under the 20 L
    threshold), then 30 L in each of that hour's last 7 days but yesterday (mean 180 / 7 L, a day
    ago 0): with day_ago the forecast is the larger of the two, without it the mean."""
    yesterday = {6 * 96 + 5: 24.0}
    every_day_but_yesterday = {d * 96 + 5: 30.0 for d in range(6)}
    for drawn, mean_l, day_ago_l in ((yesterday, 24.0 / 7, 24.0), (every_day_but_yesterday, 180.0 / 7, 0.0)):
        both = ComfortFloor(1, FloorParams(raise_c=5.0, draw_l=20.0, draw_days=7, day_ago=True), TANK)
        mean = ComfortFloor(1, FloorParams(raise_c=5.0, draw_l=20.0, draw_days=7), TANK)
        for floor in (both, mean):
            _observe_draws(floor, drawn, 7 * 96 + 4)
        np.testing.assert_allclose(mean.expected_l(), [mean_l], atol=0.05)
        np.testing.assert_allclose(both.expected_l(), [max(mean_l, day_ago_l)], atol=0.05)
        assert both.u([47.0], 45.0, [0.0]).tolist() == [1]
        assert mean.u([47.0], 45.0, [0.0]).tolist() == [int(mean_l >= 20.0)]


def test_with_draw_hours_a_draw_two_hours_ahead_calls_for_the_floor_now():
    """A day ago 24 L in the hour from step 8 after this one's time: the coming hour expects none,
    the coming 3 hours' largest is that 24 L, so a floor over 3 hours heats now (before the
    evening's load rises past the guard) and one over 1 hour does not."""
    k = 96 + 4
    floors = {hours: ComfortFloor(1, FloorParams(raise_c=5.0, draw_l=20.0, draw_hours=hours), TANK)
              for hours in (1, 3)}
    for floor in floors.values():
        _observe_draws(floor, {k - 96 + 8: 12.0, k - 96 + 9: 12.0}, k)
    np.testing.assert_allclose(floors[1].expected_l(), [0.0], atol=0.05)
    np.testing.assert_allclose(floors[3].expected_l(), [24.0], atol=0.05)
    assert [floors[h].u([47.0], 45.0, [0.0]).tolist() for h in (1, 3)] == [[0], [1]]
    with pytest.raises(ValueError, match="draw_hours must be 1..12, got 13"):
        ComfortFloor(1, FloorParams(raise_c=5.0, draw_hours=13), TANK)


def test_with_volume_margin_the_floor_heats_for_the_largest_recent_draw_the_tank_could_not_deliver():
    """draw_days 3: house 0 drew 30 L in the coming hour a day ago, house 1 30 L a day ago and
    120 L two days ago; both hours expect a draw (means 10 and 50 L, draw_l 5 L). Read now at mu
    48 C, T_b 46 C (top 52 C), the tank delivers 30 L with its last litre above T_min but not
    120 L (the premise, on the plant's own model): only house 1's floor heats, where a 5 K raise
    on T_b would heat both. With a 5 K margin the last of house 0's 30 L is short of T_min + 5 K
    too."""
    k = 3 * 96 + 4
    drawn = {k - 96: [15.0, 15.0], k - 95: [15.0, 15.0], k - 192: [0.0, 60.0], k - 191: [0.0, 60.0]}
    t_b = np.full(2, 46.0)
    heats = {}
    for margin in (0.0, 5.0):
        floor = ComfortFloor(2, FloorParams(raise_c=5.0, draw_l=5.0, draw_days=3, volume_margin_c=margin), TANK)
        _observe_draws(floor, drawn, k)
        floor.observe(k, [48.0, 48.0], [0, 0])   # a second reading of step k replaces the first
        np.testing.assert_allclose(floor.largest_l(), [30.0, 120.0], atol=0.2)
        heats[margin] = floor.u(t_b, 45.0, np.zeros(2)).tolist()
    model = TwoLayerTank(TANK, n=2)
    model.t_bottom_c, model.t_top_c = t_b.copy(), np.full(2, 52.0)
    model.step(np.zeros(2, dtype=np.int8), np.array([30.0, 120.0]))
    assert 45.0 + 5.0 > model.t_top_c[0] >= 45.0 > model.t_top_c[1]   # the premise
    assert heats == {0.0: [0, 1], 5.0: [1, 1]}
    raised = ComfortFloor(2, FloorParams(raise_c=5.0, draw_l=5.0, draw_days=3), TANK)
    _observe_draws(raised, drawn, k)
    assert raised.u(t_b, 45.0, np.zeros(2)).tolist() == [1, 1]
    with pytest.raises(ValueError, match="choose one"):
        ComfortFloor(1, FloorParams(raise_c=5.0, adapt_step_c=0.5, volume_margin_c=0.0), TANK)


def test_the_adaptive_raise_moves_on_the_agents_cold_draws_against_hcs():
    """Two 48 C tanks; house 0's agent heats to T_max (55 C), house 1's idles as HC does between
    the limits; then both draw 120 L. From 48 C that draw runs the outlet below T_min (HC's tank,
    and house 1's), from 55 C it does not (house 0's): house 0's raise falls by target x step,
    house 1's rises by step and falls by target x step. The floor only reads mu and T_b."""
    band = ComfortBand()
    params = FloorParams(raise_c=7.0, draw_l=20.0, adapt_step_c=0.5, adapt_target=0.8)
    floor = ComfortFloor(2, params, TANK, band)
    plant = TwoLayerTank(TANK, n=2, t_init_c=48.0)
    u = np.zeros(2, dtype=np.int8)
    outlet = None
    for k in range(12):
        floor.observe(k, plant.t_mean_c, u, t_backup_c=plant.t_backup_c)
        u = backup_action(plant.t_backup_c, np.array([1, 0]), band)
        outlet = plant.step(u, np.full(2, 120.0 if k == 10 else 0.0)).t_outlet_c
        if k == 10:
            assert outlet[0] >= band.t_min_c > outlet[1]  # the premise: 55 C holds, 48 C does not
            assert plant.t_bottom_c[1] > band.t_min_c - 20  # (house 1 and HC: the same tank)
    np.testing.assert_allclose(floor.draw_raise_c, [7.0 - 0.4, 7.0 + 0.5 - 0.4])
    # the draw trigger holds each house's own raise; no draw is expected here, so it stays off
    assert not floor.u(plant.t_backup_c, band.t_min_c, np.zeros(2)).any()
    saved = floor.get_state()
    again = ComfortFloor(2, params, TANK, band)
    again.set_state(saved)
    np.testing.assert_array_equal(again.draw_raise_c, floor.draw_raise_c)
    np.testing.assert_array_equal(again.hc.t_top_c, floor.hc.t_top_c)


def test_the_adaptive_raise_stays_within_its_range_and_needs_t_b():
    params = FloorParams(raise_c=1.0, adapt_step_c=2.0, adapt_target=0.01, adapt_min_c=0.5, adapt_max_c=3.0)
    floor = ComfortFloor(1, params, TANK)
    with pytest.raises(ValueError, match="needs T_b"):
        floor.observe(0, [50.0], [0])
    with pytest.raises(ValueError, match="adapt_min_c <= its start"):
        ComfortFloor(1, FloorParams(raise_c=5.0, adapt_step_c=1.0, adapt_max_c=3.0), TANK)
    plant = TwoLayerTank(TANK, n=1, t_init_c=46.0)
    for k in range(6):   # an 80 L draw every step from a cold tank: each draw cold, +2 K - 0.02 K
        floor.observe(k, plant.t_mean_c, [0], t_backup_c=plant.t_backup_c)
        plant.step(np.zeros(1, dtype=np.int8), np.full(1, 80.0))
    assert floor.draw_raise_c[0] == 3.0
