"""The optimum's polish (ewh_control.planning.polish): block MILPs that improve a realised schedule."""

import numpy as np

from ewh_control.planning.house_bound import bound_blocks
from ewh_control.planning.model import TankModel
from ewh_control.planning.optimum import realise
from ewh_control.planning.polish import play, polish, replaces
from ewh_control.planning.problem import run_window
from ewh_sim.comfort import ComfortBand
from ewh_sim.importer import load_house
from ewh_sim.tank import TankParams, TwoLayerTank
from tariff_monitor.tariff import TariffParams

BAND, TANK, TARIFF = ComfortBand(), TankParams(), TariffParams()


def _setup(days: int, name: str = "house1"):
    house = load_house(name, days=days)
    model = TankModel.from_params(TANK)
    stamps = house.start_s + house.step_s * np.arange(len(house))
    year = run_window(stamps, house.pv_w, house.load_w, model.draw_energy_j(house.draw_l), TARIFF, house.step_s)
    return house, model, year, bound_blocks(house.start_s, len(house), house.step_s, TARIFF.timezone, 96)


def test_play_is_the_plant_run_the_experiment_scores():
    """play's offtake and cold draws are those of realise (the env and the meter) for a schedule."""
    house, *_ = _setup(2)
    u = (np.arange(len(house)) % 7 == 0).astype(np.int8)
    off, cold = play(TwoLayerTank(TANK, n=1, t_init_c=50.0), house, TANK, BAND, u, 0)
    summary, trace = realise(house, u, TANK, BAND, TARIFF)
    np.testing.assert_allclose(off, np.maximum(0.0, (house.load_w + trace["p_ewh_w"] - house.pv_w) / 1000.0))
    assert cold == summary["comfort_violations"]


def test_polish_makes_a_poor_schedule_cheaper_and_no_colder():
    """From a schedule that never heats (the backup H alone keeps T_b at T_min), each day's
    block is planned again: the polished run is cheaper, no colder, and a second polish finds
    nothing left to gain on the days it already planned."""
    house, model, year, days = _setup(3)
    poor = np.zeros(len(house), dtype=np.int8)
    before, _ = realise(house, poor, TANK, BAND, TARIFF)
    u, detail = polish(house, poor, model, year, days, TANK, BAND, TARIFF, 50.0, 0.0, 5.0)
    after, _ = realise(house, u, TANK, BAND, TARIFF)
    assert detail["blocks"] == len(np.unique(days)) and detail["replaced"] >= 1
    assert after["bill_eur"]["total_eur"] < before["bill_eur"]["total_eur"] - 0.05
    assert after["comfort_violations"] <= before["comfort_violations"]
    again, _ = polish(house, u, model, year, days, TANK, BAND, TARIFF, 50.0, 0.0, 5.0)
    assert realise(house, again, TANK, BAND, TARIFF)[0]["bill_eur"]["total_eur"] <= after["bill_eur"]["total_eur"]


def test_polish_keeps_a_block_it_cannot_improve():
    """A block is replaced only when it realises cheaper: the polish of a schedule it already
    polished changes no block of a one-day run (one block, planned from the same state)."""
    house, model, year, _ = _setup(1)
    one = np.zeros(len(house), dtype=int)
    u, _ = polish(house, np.zeros(len(house), dtype=np.int8), model, year, one, TANK, BAND, TARIFF, 50.0, 0.0, 5.0)
    same, detail = polish(house, u, model, year, one, TANK, BAND, TARIFF, 50.0, 0.0, 5.0)
    assert detail == {"blocks": 1, "replaced": 0, "not_optimal": 0}
    np.testing.assert_array_equal(same, u)


def test_tank_copy_is_independent():
    tank = TwoLayerTank(TANK, n=1, t_init_c=50.0)
    twin = tank.copy()
    tank.step(1, 0.0)
    assert twin.t_bottom_c[0] == 50.0 and tank.t_bottom_c[0] > 50.0
    assert twin.copy().t_top_c[0] == 50.0



def test_a_polished_run_is_never_dearer_or_colder_than_its_input():
    """On a run of a few days, where a block and the next are most of it, the two-block
    judgement holds for the whole run: random schedules on house5 (whose draws outrun them)
    come out no dearer and with no more cold draws. Over a year it need not (house5's polished
    year was dearer and colder), which is why solve_house keeps a polish only when it realises
    cheaper with no more cold draws (test_planning)."""
    house, model, year, days = _setup(4, "house5")
    for seed in range(3):
        rng = np.random.default_rng(seed)
        given = (rng.random(len(house)) < (0.03, 0.1, 0.4)[seed]).astype(np.int8)
        before, _ = realise(house, given, TANK, BAND, TARIFF)
        u, _ = polish(house, given, model, year, days, TANK, BAND, TARIFF, 50.0, 0.2, 2.0)
        after, _ = realise(house, u, TANK, BAND, TARIFF)
        assert after["bill_eur"]["total_eur"] <= before["bill_eur"]["total_eur"] + 1e-9
        assert after["comfort_violations"] <= before["comfort_violations"]


def test_a_plan_replaces_a_block_by_comfort_first_then_cost():
    """(cold draws over the input's count, cold draws, cost [EUR]): a plan that runs over the
    input's cold draws by less wins at any cost; else it must be no colder and cheaper."""
    assert replaces((0, 2, 30.0), (1, 3, 20.0))
    assert not replaces((1, 3, 20.0), (0, 2, 30.0))
    assert replaces((0, 1, 19.9), (0, 1, 20.0)) and replaces((0, 0, 19.9), (0, 1, 20.0))
    assert not replaces((0, 2, 19.0), (0, 1, 20.0))
    assert not replaces((0, 1, 20.0), (0, 1, 20.0))
    assert not replaces((2, 4, 19.0), (2, 3, 20.0)) and replaces((2, 3, 19.0), (2, 3, 20.0))
