"""Two-layer tank: hand-calculated heat balances and energy conservation over a year."""

import math

import numpy as np
import pytest

from ewh_sim.comfort import ComfortBand, backup_action
from ewh_sim.household import default_house
from ewh_sim.tank import TankParams, TwoLayerTank, heat_capacity_j_per_k

P = TankParams()
C_TOP = heat_capacity_j_per_k(P.top_volume_l)
C_BOT = heat_capacity_j_per_k(P.bottom_volume_l)


def test_geometry_by_hand():
    # 200 L, 1.2 m: d = sqrt(4 * 0.2 / (pi * 1.2)) = 0.46066 m
    assert P.diameter_m == pytest.approx(0.460659, rel=1e-5)
    side = math.pi * 0.460659 * 1.2
    lid = math.pi * 0.460659 ** 2 / 4
    assert P.ua_top_w_per_k == pytest.approx(0.9 * (side / 3 + lid), rel=1e-5)
    assert P.ua_bottom_w_per_k == pytest.approx(0.9 * (2 * side / 3 + lid), rel=1e-5)
    assert P.ua_top_w_per_k + P.ua_bottom_w_per_k == pytest.approx(0.9 * (side + 2 * lid), rel=1e-5)


def test_heating_without_loss_raises_mean_by_p_dt_over_c():
    params = TankParams(u_w_per_m2k=1e-12)
    tank = TwoLayerTank(params, t_init_c=50.0)
    r = tank.step(1, 0.0)
    # 2400 W for 900 s into 200 L: dT = 2400 * 900 / (200 * 0.988 * 4181) = 2.6143 K
    assert tank.t_mean_c[0] - 50.0 == pytest.approx(2400 * 900 / (200 * 0.988 * 4181), rel=1e-9)
    assert r.p_el_w[0] == 2400.0 and r.e_el_j[0] == 2400.0 * 900
    # heating the bottom inverts the layers every substep, so buoyancy keeps them mixed
    assert tank.t_top_c[0] == pytest.approx(tank.t_bottom_c[0], abs=1e-9)


def test_standby_decay_of_a_stratified_tank_is_exponential_per_layer():
    tank = TwoLayerTank(P)
    tank.t_top_c[:] = 60.0
    tank.t_bottom_c[:] = 40.0
    r = tank.step(0, 0.0)
    top = P.ambient_c + (60.0 - P.ambient_c) * math.exp(-900 * P.ua_top_w_per_k / C_TOP)
    bot = P.ambient_c + (40.0 - P.ambient_c) * math.exp(-900 * P.ua_bottom_w_per_k / C_BOT)
    assert tank.t_top_c[0] == pytest.approx(top, rel=1e-12)
    assert tank.t_bottom_c[0] == pytest.approx(bot, rel=1e-12)
    assert r.e_loss_j[0] == pytest.approx(C_TOP * (60.0 - top) + C_BOT * (40.0 - bot), rel=1e-9)
    assert np.isnan(r.t_outlet_c[0]) and r.e_draw_j[0] == 0.0


def test_small_draw_removes_its_volume_at_tank_temperature():
    tank = TwoLayerTank(TankParams(u_w_per_m2k=1e-12, tap_c=100.0), t_init_c=50.0)
    u0 = tank.heat_content_j[0]
    r = tank.step(0, 1.5)
    # 1.5 L spread over 15 substeps: the top hardly cools, so ~ rho c V (50 - 10)
    assert r.e_draw_j[0] == pytest.approx(1.5 * 0.988 * 4181 * 40.0, rel=1e-3)
    assert u0 - tank.heat_content_j[0] == pytest.approx(r.e_draw_j[0], rel=1e-9)
    assert r.t_outlet_c[0] == pytest.approx(50.0, abs=0.01)


def test_mixing_valve_takes_only_the_hot_water_the_tap_needs():
    tank = TwoLayerTank(TankParams(u_w_per_m2k=1e-12), t_init_c=50.0)
    r = tank.step(0, 1.5)
    # 1.5 L at the 40 C tap from 50 C tank water and 10 C inlet: 1.5 * 30/40 = 1.125 L hot,
    # the tap's heat relative to inlet: rho c * 1.5 L * (40 - 10)
    assert r.e_draw_j[0] == pytest.approx(1.5 * 0.988 * 4181 * 30.0, rel=1e-3)
    cold = TwoLayerTank(TankParams(u_w_per_m2k=1e-12), t_init_c=30.0)
    r = cold.step(0, 1.5)
    # a tank colder than the tap gives its water unmixed: rho c * 1.5 L * (30 - 10)
    assert r.e_draw_j[0] == pytest.approx(1.5 * 0.988 * 4181 * 20.0, rel=1e-3)


def test_safety_cutout_acts_within_the_step():
    tank = TwoLayerTank(P, t_init_c=64.0)
    r = tank.step(1, 0.0)
    assert r.cutout[0]
    # one substep heats the mixed tank by at most 2400 * 60 / C_total = 0.17 K past the cut-out
    assert tank.t_bottom_c[0] <= P.cutout_c + 2400 * 60 / (C_TOP + C_BOT)
    assert r.p_el_w[0] < 2400.0


def test_vectorised_tanks_equal_single_tanks():
    on = np.array([1, 0, 1, 1])
    draws = np.array([0.0, 12.0, 40.0, 3.0])
    fleet = TwoLayerTank(P, n=4, t_init_c=48.0)
    singles = [TwoLayerTank(P, t_init_c=48.0) for _ in range(4)]
    for _ in range(20):
        r = fleet.step(on, draws)
        for i, s in enumerate(singles):
            ri = s.step(on[i], draws[i])
            assert ri.p_el_w[0] == r.p_el_w[i]
    np.testing.assert_array_equal(fleet.t_top_c, [s.t_top_c[0] for s in singles])


def test_energy_is_conserved_to_round_off_over_a_year():
    """dU = E_el - E_loss - E_draw, step by step and summed over 365 days, for 3 houses at once."""
    houses = [default_house(seed=s) for s in range(3)]
    draws = np.stack([h.draw_l for h in houses], axis=1)
    band = ComfortBand()
    tank = TwoLayerTank(P, n=3, t_init_c=50.0)
    u = np.zeros(3)
    u_start = tank.heat_content_j.copy()
    total = np.zeros(3)
    heating = np.zeros(3)
    worst_step = 0.0
    for k in range(draws.shape[0]):
        before = tank.heat_content_j
        u = backup_action(tank.t_backup_c, u, band)
        r = tank.step(u, draws[k])
        flows = r.e_el_j - r.e_loss_j - r.e_draw_j
        worst_step = max(worst_step, float(np.max(np.abs(tank.heat_content_j - before - flows))))
        total += flows
        heating += r.e_el_j
    assert worst_step < 1e-6 * float(np.max(u_start))      # J, per step
    np.testing.assert_allclose(tank.heat_content_j - u_start, total, rtol=0, atol=1e-9 * u_start[0])
    # and the year did real work: about 9 kWh/day of heating for about 190 L/day
    assert np.all(heating / 3.6e6 > 2500.0)


@pytest.mark.parametrize("field, value", [("volume_l", 0.0), ("rated_power_w", -1.0),
                                          ("u_w_per_m2k", float("nan")), ("substep_s", 7.0),
                                          ("top_volume_fraction", 1.0), ("cutout_c", 150.0),
                                          ("tap_c", 5.0)])
def test_impossible_parameters_name_themselves(field, value):
    with pytest.raises(ValueError, match=field):
        TankParams(**{field: value})


def test_out_of_range_inputs_are_refused():
    tank = TwoLayerTank(P)
    with pytest.raises(ValueError, match="draw_l"):
        tank.step(0, P.max_draw_l_per_step + 1)
    with pytest.raises(ValueError, match="0 or 1"):
        tank.step(0.5, 0.0)
