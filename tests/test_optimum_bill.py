"""The optimum's cost terms pinned: a bill by hand, and the bound two-sided against brute force.

Each cost term of the optimum's programme and bound (energy price and tax, fixed tax, the
capacity weight per month, the programme's constant) changes these numbers: a hand-written bill
of Eq. 1-3 on a window across a month boundary, and tiny windows where the capacity fee binds,
whose proven bound must equal the best of every on/off schedule run through the plant, backup H
and meter (so a bound that drops a term, too low, fails as surely as one too high).
"""

from datetime import datetime
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from ewh_control.planning.optimum import solve_house
from ewh_sim.comfort import ComfortBand
from ewh_sim.household import HouseholdData
from ewh_sim.tank import TankParams
from tariff_monitor.tariff import TariffParams

BAND, TANK, TARIFF = ComfortBand(), TankParams(), TariffParams()
TZ = ZoneInfo("Europe/Brussels")
# 30 November 2021, 23:30 local: two quarters in November, the rest in December (no DST change)
NOV_END_S = datetime(2021, 11, 30, 23, 30, tzinfo=TZ).timestamp()


def _house(load_kw, pv_kw=None, draw_l=None, start_s=NOV_END_S) -> HouseholdData:
    n = len(load_kw)
    return HouseholdData(name="tiny", start_s=start_s, load_w=1000.0 * np.asarray(load_kw, float),
                         pv_w=1000.0 * np.asarray(pv_kw if pv_kw is not None else np.zeros(n), float),
                         draw_l=np.asarray(draw_l if draw_l is not None else np.zeros(n), float))


def test_a_tiny_bill_by_hand_is_the_optimum_and_its_bound():
    """Four quarters across 30 Nov / 1 Dec, a warm tank and no draws: the heater stays off, and
    realised bill and bound are Eq. 3 written out: (lambda_E + lambda_tax^E) E + lambda_P x MMP x
    covered share of a year + lambda_tax x that share, MMP the mean of the two months' peaks, each
    floored at 2.5 kW (Eq. 1)."""
    house = _house(load_kw=[3.0, 1.0, 0.5, 2.0], pv_kw=[0.0, 2.0, 0.0, 0.0])
    result = solve_house(house, t_init_c=50.0, margin_c=0.0)
    assert result.u.tolist() == [0, 0, 0, 0]
    offtake_kwh = (3.0 + 0.0 + 0.5 + 2.0) * 0.25             # the PV quarter injects 1 kW, unpaid
    energy = 0.20 * offtake_kwh + 0.0524 * offtake_kwh
    share = (2 * 900 / (30 * 86400) + 2 * 900 / (31 * 86400)) / 12   # of November, of December
    mmp_kw = (max(2.5, 3.0) + max(2.5, 2.0)) / 2
    hand = energy + 47.78 * mmp_kw * share + 80.0 * share
    assert result.realised_eur == pytest.approx(hand, rel=1e-12)
    assert result.bound_eur == pytest.approx(hand, rel=1e-9)


# Windows of 12 quarters across the November / December boundary where the capacity fee decides
# when to heat: draws force about two quarters of heating, the load leaves some quarters near or
# above the 2.5 kW floor (heating there sets a peak) and others low.
CAPACITY_CASES = {
    "evening peak before midnight": dict(
        load_kw=[2.6, 0.3, 2.2, 0.4, 0.6, 2.8, 0.2, 0.3, 1.9, 0.5, 2.7, 0.3],
        draw_l=[0, 0, 25, 0, 0, 0, 0, 0, 30, 0, 0, 0], t_init_c=46.5),
    "high load everywhere": dict(
        load_kw=[2.4, 2.7, 2.5, 3.1, 2.6, 2.45, 2.9, 2.55, 2.7, 2.5, 3.0, 2.6],
        draw_l=[0, 20, 0, 0, 0, 0, 0, 35, 0, 0, 0, 0], t_init_c=46.0),
}


@pytest.mark.parametrize("case", CAPACITY_CASES, ids=list(CAPACITY_CASES))
def test_bound_and_realised_optimum_equal_brute_force_where_the_capacity_fee_binds(brute_force, case):
    spec = dict(CAPACITY_CASES[case])
    t_init = spec.pop("t_init_c")
    house = _house(**spec, start_s=NOV_END_S - 4 * 900)    # 6 quarters in each month
    best, _ = brute_force(house, t_init)
    result = solve_house(house, t_init_c=t_init, margin_c=0.0)
    assert result.realised_eur == pytest.approx(best, rel=1e-12)
    assert result.bound_eur == pytest.approx(best, rel=1e-6)
    # the fee binds: the cheapest schedule's peaks are above the floor in both months
    peaks = [kw for _, kw in result.realised["monthly_peaks_kw"]]
    assert len(peaks) == 2 and min(peaks) > TARIFF.peak_floor_kw


@pytest.mark.parametrize("block_steps", [1, 3, 5])
def test_lagrangian_bound_of_relaxed_blocks_is_the_lp_and_of_binary_blocks_above_it(brute_force, block_steps):
    """Weak duality, both ways: priced by the LP's own duals, blocks solved as LPs add up to the
    LP optimum exactly (every term of L(y) in place), and as MILPs to no less; a peak's price is
    split between its blocks and what is left for p_j itself."""
    from ewh_control.planning.bound import lagrangian_bound
    from ewh_control.planning.model import TankModel
    from ewh_control.planning.problem import programme, run_window

    spec = dict(CAPACITY_CASES["evening peak before midnight"])
    t_init = spec.pop("t_init_c")
    house = _house(**spec, start_s=NOV_END_S - 4 * 900)
    model = TankModel(TANK)
    stamps = house.start_s + house.step_s * np.arange(len(house))
    window = run_window(stamps, house.pv_w, house.load_w, model.draw_energy_j(house.draw_l), TARIFF,
                        house.step_s)
    prog = programme(model, window, t_init, 0.0, BAND, TARIFF, margin_c=0.0)
    blocks = np.arange(len(house)) // block_steps
    upper = np.full(prog.j, 6.0)
    relaxed = lagrangian_bound(prog, blocks, upper, integer=False)
    assert relaxed.bound_eur == pytest.approx(relaxed.lp_eur, rel=1e-9)
    binary = lagrangian_bound(prog, blocks, upper)
    fixed = 80.0 * (6 * 900 / (30 * 86400) + 6 * 900 / (31 * 86400)) / 12
    assert relaxed.lp_eur - 1e-9 <= binary.bound_eur <= brute_force(house, t_init)[0] - fixed + 1e-9


def test_the_day_bound_cuts_its_days_in_the_afternoon():
    """Bound blocks start at 14:00 local (after the PV heating) rather than at the run's midnight:
    any partition is a proven bound, and on house1's first week this one is the tighter (the
    night's fractional trickle heating is not split between two day MILPs)."""
    from ewh_control.planning.bound import lagrangian_bound
    from ewh_control.planning.house_bound import bound_blocks, proven_bound
    from ewh_control.planning.model import TankModel
    from ewh_control.planning.problem import programme, run_window
    from ewh_sim.importer import load_house

    house = load_house("house1", days=7)
    n = len(house)
    blocks = bound_blocks(house.start_s, n, house.step_s, TARIFF.timezone)
    assert np.flatnonzero(np.diff(blocks)).tolist() == list(range(55, n, 96))   # 14:00 each day
    detail = proven_bound(house, time_limit_s=60.0)[1]     # limits a loaded machine never reaches
    model = TankModel(TANK)
    stamps = house.start_s + house.step_s * np.arange(n)
    window = run_window(stamps, house.pv_w, house.load_w, model.draw_energy_j(house.draw_l), TARIFF, house.step_s)
    upper = np.full(window.peak_floor_kw.size, float(house.load_w.max() + TANK.rated_power_w) / 1000)
    midnight = lagrangian_bound(programme(model, window, 50.0, 0.0, BAND, TARIFF, margin_c=0.0), np.arange(n) // 96,
                                upper, time_limit_s=60.0)
    fixed = detail["lp_eur"] - midnight.lp_eur    # the same LP; the report's figures hold the fixed tax
    assert detail["lagrangian_eur"] - fixed > midnight.bound_eur + 0.03
    # the optimum's blocks are two of those days each (14:00 every other day): the coarser
    # partition of the same cuts, so with the same duals never below the day blocks' bound
    pairs = bound_blocks(house.start_s, n, house.step_s, TARIFF.timezone, block_steps=192)
    assert np.flatnonzero(np.diff(pairs)).tolist() == list(range(55, n, 192))
    days = lagrangian_bound(programme(model, window, 50.0, 0.0, BAND, TARIFF, margin_c=0.0), blocks, upper,
                            time_limit_s=60.0)
    assert detail["lagrangian_eur"] - fixed >= days.bound_eur - 1e-6


def _house1_four_days():
    """house1's first four days as the bound's programme (comfort at T_min, no margin): (programme,
    each month peak's upper bound [kW], the day blocks, the 2-day blocks) of `house_bound`."""
    from ewh_control.planning.house_bound import bound_blocks
    from ewh_control.planning.model import TankModel
    from ewh_control.planning.problem import programme, run_window
    from ewh_sim.importer import load_house

    house = load_house("house1", days=4)
    n = len(house)
    model = TankModel(TANK)
    stamps = house.start_s + house.step_s * np.arange(n)
    window = run_window(stamps, house.pv_w, house.load_w, model.draw_energy_j(house.draw_l), TARIFF, house.step_s)
    prog = programme(model, window, 50.0, 0.0, BAND, TARIFF, margin_c=0.0)
    upper = np.full(window.peak_floor_kw.size, float(house.load_w.max() + TANK.rated_power_w) / 1000)
    return (prog, upper, bound_blocks(house.start_s, n, house.step_s, TARIFF.timezone),
            bound_blocks(house.start_s, n, house.step_s, TARIFF.timezone, block_steps=192))


def test_a_bound_block_stopped_early_counts_its_days_when_they_prove_more(monkeypatch):
    """A block split into its days is the bound of another partition with the same duals: with
    every 2-day block's MILP taken as stopped early 1 EUR below its proof, the bound is exactly
    the day blocks' own (every dualised row between the days in place); solved to the end, no
    block is split, and a partition the split does not refine is refused."""
    from ewh_control.planning import bound

    prog, upper, days, pairs = _house1_four_days()
    by_days = bound.lagrangian_bound(prog, days, upper, time_limit_s=60.0)
    whole = bound.lagrangian_bound(prog, pairs, upper, time_limit_s=60.0, split_of_step=days)
    assert whole.not_optimal == whole.split == 0 and whole.bound_eur >= by_days.bound_eur - 1e-9
    solve = bound._block_bound

    def stopped_early(h, prog, csc, part, d, *args):
        value, optimal, best = solve(h, prog, csc, part, d, *args)
        return (value - 1.0, False, best) if part is pairs_seen[0] else (value, optimal, best)

    pairs_seen = []
    partition = bound._partition
    monkeypatch.setattr(bound, "_partition", lambda *a: pairs_seen.append(r := partition(*a)) or r)
    monkeypatch.setattr(bound, "_block_bound", stopped_early)
    split = bound.lagrangian_bound(prog, pairs, upper, time_limit_s=60.0, split_of_step=days)
    assert split.not_optimal == split.split == whole.blocks == 3
    assert split.bound_eur == pytest.approx(by_days.bound_eur, abs=1e-6)
    assert split.split_gain_eur == pytest.approx(by_days.bound_eur - whole.bound_eur + 3.0, abs=1e-6)
    with pytest.raises(ValueError, match="split_of_step must refine day_of_step"):
        bound.lagrangian_bound(prog, days, upper, split_of_step=pairs)


def test_the_bound_solves_again_the_stopped_blocks_with_the_largest_open_gaps(monkeypatch):
    """With every block's first MILP taken as stopped early (block d proving 1 + d EUR too little,
    its best schedule 1 EUR above the exact value: open 2 + d EUR), `refine_blocks` 1 solves again
    only the block with the largest open gap and gains its 1 + d EUR; refining all of them restores
    the exact bound; a second solve that proves less than the first never lowers the bound."""
    from ewh_control.planning import bound

    prog, upper, _, pairs = _house1_four_days()
    exact = bound.lagrangian_bound(prog, pairs, upper, time_limit_s=60.0)
    assert exact.not_optimal == exact.refined == 0 and exact.blocks == 3
    solve = bound._block_bound

    def first_pass_stops(h, prog, csc, part, d, col_lo, col_hi, time_limit_s, *args):
        value, optimal, best = solve(h, prog, csc, part, d, col_lo, col_hi, time_limit_s, *args)
        if time_limit_s == 60.0:
            return value - 1.0 - d, False, value + 1.0
        return (value - 5.0, False, best) if worse_again else (value, optimal, best)

    monkeypatch.setattr(bound, "_block_bound", first_pass_stops)
    worse_again = False
    stopped = bound.lagrangian_bound(prog, pairs, upper, time_limit_s=60.0)
    one = bound.lagrangian_bound(prog, pairs, upper, time_limit_s=60.0, refine_blocks=1, refine_time_limit_s=61.0)
    every = bound.lagrangian_bound(prog, pairs, upper, time_limit_s=60.0, refine_blocks=5, refine_time_limit_s=61.0)
    assert stopped.bound_eur == pytest.approx(exact.bound_eur - 6.0, abs=1e-6)      # 1 + 2 + 3 EUR short
    assert one.refined == 1 and one.refine_gain_eur == pytest.approx(3.0, abs=1e-6)  # block 2: open 4 EUR
    assert every.refined == 3 and every.bound_eur == pytest.approx(exact.bound_eur, abs=1e-6)
    worse_again = True
    assert bound.lagrangian_bound(prog, pairs, upper, time_limit_s=60.0, refine_blocks=3,
                                  refine_time_limit_s=61.0).bound_eur == pytest.approx(stopped.bound_eur, abs=1e-9)


def _least_peaks_by_enumeration(model, window, t0_c: float) -> np.ndarray:
    """Each month's least peak [kW] over every on/off schedule the programme's rows allow
    (written out here from the model: heat balance, Lindley stratification, T_b >= the comfort
    floor, heating only from T <= T_max), found by trying all of them."""
    import itertools

    from ewh_control.planning.problem import self_heating_backup_c

    e = np.asarray(window.e_draw_j, dtype=float)
    floor_b = np.minimum(BAND.t_min_c, self_heating_backup_c(model, t0_c, 0.0, e, BAND)[1:] - 1e-6)
    t_hi = max(BAND.t_max_c + model.heat_rise_k, t0_c)
    net0_kw = (window.load_w - window.pv_w) / 1000.0
    least = np.full(len(window.peak_floor_kw), np.inf)
    for u in itertools.product((0, 1), repeat=len(e)):
        u = np.array(u)
        t, s = model.simulate(t0_c, 0.0, u, e)
        if (np.any(t[1:] - model.f_top * s[1:] < floor_b - 1e-9) or np.any(t[1:] > t_hi + 1e-9)
                or np.any(t[1:-1][u[1:] == 1] > BAND.t_max_c + 1e-9)):
            continue
        off = np.maximum(net0_kw + model.p_w / 1000.0 * u, 0.0)
        for j in range(len(least)):
            least[j] = min(least[j], max(window.peak_floor_kw[j], off[window.month == j].max()))
    return least


def test_least_month_peaks_are_what_every_allowed_schedule_reaches():
    """A bath drains the tank during December's evening load: every schedule the programme allows
    heats through part of it, so December's peak is at least the load plus the element, above
    the household's own peak. As one block (the run's first state) `min_peaks_kw` equals the
    least peak of all 2^12 schedules; split into blocks whose first state is free it proves
    less, never more, and never less than the household alone."""
    from ewh_control.planning.bound import min_peaks_kw
    from ewh_control.planning.model import TankModel
    from ewh_control.planning.problem import programme, run_window

    load = [0.4, 0.5, 2.9, 0.3, 0.6, 0.4, 0.5, 1.9, 2.2, 0.6, 0.3, 0.4]
    draw = [0, 0, 0, 0, 0, 0, 0, 60, 60, 0, 0, 0]
    house = _house(load_kw=load, draw_l=draw, start_s=NOV_END_S - 4 * 900)   # 6 quarters a month
    model = TankModel(TANK)
    stamps = house.start_s + house.step_s * np.arange(len(house))
    window = run_window(stamps, house.pv_w, house.load_w, model.draw_energy_j(house.draw_l), TARIFF,
                        house.step_s)
    prog = programme(model, window, 50.0, 0.0, BAND, TARIFF, margin_c=0.0)
    upper = np.full(prog.j, 6.0)
    household = prog.col_lo[3 * prog.n:]
    exact = _least_peaks_by_enumeration(model, window, 50.0)
    one_block = min_peaks_kw(prog, np.zeros(len(house), dtype=int), upper)
    assert one_block == pytest.approx(exact, abs=1e-6)
    assert one_block[1] > household[1] + 1.0       # December heats through the evening load
    assert one_block[0] == pytest.approx(household[0])
    split = min_peaks_kw(prog, np.arange(len(house)) // 4, upper)
    assert np.all(household - 1e-9 <= split) and np.all(split <= one_block + 1e-6)


def test_the_optimum_starts_its_bound_and_schedule_from_the_least_month_peaks():
    """solve_house raises each month's peak floor to its proven least peak before the year LP and
    relax-and-fix: on the evening-bath run December's floor is the one min_peaks_kw proves over
    the bound's blocks (a plain window's would be the household's own), and the bound it gives
    stays under the realised bill. (Here the LP reaches that peak by itself; on house1's July it
    does not: docs/planning.md.)"""
    from ewh_control.planning.bound import min_peaks_kw
    from ewh_control.planning.house_bound import BOUND_BLOCK_STEPS, bound_blocks
    from ewh_control.planning.model import TankModel
    from ewh_control.planning.problem import programme, run_window

    load = [0.4, 0.5, 2.9, 0.3, 0.6, 0.4, 0.5, 1.9, 2.2, 0.6, 0.3, 0.4]
    draw = [0, 0, 0, 0, 0, 0, 0, 60, 60, 0, 0, 0]
    house = _house(load_kw=load, draw_l=draw, start_s=NOV_END_S - 4 * 900)
    model = TankModel(TANK)
    stamps = house.start_s + house.step_s * np.arange(len(house))
    plain = run_window(stamps, house.pv_w, house.load_w, model.draw_energy_j(house.draw_l), TARIFF, house.step_s)
    prog = programme(model, plain, 50.0, 0.0, BAND, TARIFF, margin_c=0.0)
    floors = min_peaks_kw(prog, bound_blocks(house.start_s, len(house), house.step_s, TARIFF.timezone,
                                             BOUND_BLOCK_STEPS), np.full(prog.j, 6.0))
    result = solve_house(house, block_bound=False)
    assert result.bound_detail["min_peaks_kw"] == pytest.approx(floors, abs=1e-6)
    assert floors[1] > plain.peak_floor_kw[1] + 1.0
    assert result.bound_eur <= result.realised_eur
