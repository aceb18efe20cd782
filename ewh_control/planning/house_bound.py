"""The proven lower bound of a house's whole run (the optimum's yardstick, docs/planning.md):
the run's programme with comfort at T_min, each month's peak floor raised to its proven least
peak, the larger of its LP relaxation and its Lagrangian bound over 2-day blocks, plus the
fixed tax (Eq. 3). The house-level side of `bound`, which works on a programme alone."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ewh_control.planning.bound import lagrangian_bound, min_peaks_kw
from ewh_control.planning.model import TankModel
from ewh_control.planning.problem import Window, local_months, programme, run_window
from ewh_sim.comfort import ComfortBand
from ewh_sim.household import HouseholdData
from ewh_sim.tank import TankParams
from tariff_monitor.tariff import TariffParams

BOUND_BLOCK_STEPS = 192   # the Lagrangian bound's blocks: two days of 15-min steps
BOUND_TIME_LIMIT_S = 5.0  # wall-time limit of each block MILP; what HiGHS has proven by then counts
BOUND_CUT_HOUR = 14   # local hour the Lagrangian bound's blocks start at
BOUND_REFINE_BLOCKS = 24        # stopped blocks solved again, largest open gap first (bound.lagrangian_bound)
BOUND_REFINE_TIME_LIMIT_S = 30.0  # ... each with this wall-time limit


def bound_blocks(start_s: float, n: int, step_s: float, timezone: str, block_steps: int = 96,
                 cut_hour: int = BOUND_CUT_HOUR) -> np.ndarray:
    """Block index of each of n steps for the Lagrangian bound: blocks of `block_steps`; when
    they are whole days, the first cut at the first local `cut_hour`:00 (an hour off after a DST
    change), else from the run's start. Any partition gives a proven bound; cut in the
    afternoon, after the PV heating, a day passes on a full tank whose heat the LP duals price
    well, not the night's floor-hugging trickle of fractional heating, which a midnight cut
    splits between two day MILPs (house1's year: 811.40 -> 818.74 EUR, docs/planning.md)."""
    from datetime import datetime
    from zoneinfo import ZoneInfo

    steps = np.arange(n)
    day_steps = int(round(86400 / step_s))
    if block_steps % day_steps or day_steps * step_s != 86400:
        return steps // block_steps
    local = datetime.fromtimestamp(start_s, ZoneInfo(timezone))
    first_cut = int((cut_hour * 3600 - (local.hour * 3600 + local.minute * 60)) // step_s) % day_steps
    return (steps + (block_steps - first_cut) % block_steps) // block_steps


def proven_bound(house: HouseholdData, tank: TankParams = TankParams(), band: ComfortBand = ComfortBand(),
                 tariff: TariffParams = TariffParams(), t_init_c: float = 50.0,
                 block_steps: int = BOUND_BLOCK_STEPS, time_limit_s: float = BOUND_TIME_LIMIT_S,
                 lp_eur: float | None = None, year: Window | None = None, refine_blocks: int = BOUND_REFINE_BLOCKS,
                 refine_time_limit_s: float = BOUND_REFINE_TIME_LIMIT_S) -> tuple[float, dict]:
    """(bound [EUR], its parts) of a house's run: the run's programme with comfort at T_min itself
    (no margin), the larger of its LP relaxation and its Lagrangian bound (MILPs of `block_steps`,
    two days, priced by the LP's duals, ewh_control.planning.bound), plus the fixed tax (Eq. 3) of
    the covered share. Two-day blocks see heat carried over a night in whole element-quarters, which
    day blocks price at the LP's fractions (house4's year: 921.60 -> 922.90 EUR, 2.5x the time); a
    block whose MILP stops at `time_limit_s` counts its two days' MILPs instead when they prove
    more (the blocks' split, `bound.lagrangian_bound`), and the `refine_blocks` of those with the
    largest open gaps are solved again at `refine_time_limit_s`; the defaults are solve_house's too. `year`,
    the run's window with its proven least month peaks (`year_window`), when the caller has it
    already."""
    model = TankModel.from_params(tank)
    n = len(house)
    stamps = house.start_s + house.step_s * np.arange(n)
    if year is None:
        year = year_window(house, model, band, tariff, t_init_c, block_steps, time_limit_s)
    fixed_eur = fixed_tax_eur(stamps, tariff, house.step_s)
    day_steps = int(round(86400 / house.step_s))
    split = (bound_blocks(house.start_s, n, house.step_s, tariff.timezone, day_steps)
             if block_steps > day_steps and block_steps % day_steps == 0 else None)
    lag = lagrangian_bound(programme(model, year, t_init_c, 0.0, band, tariff, margin_c=0.0),
                           bound_blocks(house.start_s, n, house.step_s, tariff.timezone, block_steps),
                           np.full(len(year.peak_floor_kw), _peak_upper_kw(house, model)), time_limit_s=time_limit_s,
                           split_of_step=split, refine_blocks=refine_blocks, refine_time_limit_s=refine_time_limit_s)
    lp_eur = lag.lp_eur if lp_eur is None else lp_eur
    detail = {"lp_eur": lp_eur + fixed_eur, "lagrangian_eur": lag.bound_eur + fixed_eur, "day_milps": lag.blocks,
              "day_milps_time_limit": lag.not_optimal, "split_blocks": lag.split,
              "split_gain_eur": lag.split_gain_eur, "refined_blocks": lag.refined,
              "refine_gain_eur": lag.refine_gain_eur, "refine_gains_eur": [round(g, 6) for g in lag.refine_gains_eur],
              "bound_solve_s": lag.solve_s}
    return max(lp_eur, lag.bound_eur) + fixed_eur, detail


def year_window(house: HouseholdData, model: TankModel, band: ComfortBand, tariff: TariffParams,
                t_init_c: float, block_steps: int, time_limit_s: float) -> Window:
    """The whole run's window, each month's peak floor raised to the least peak any schedule
    the bound's programme (comfort at T_min, no margin) allows can keep it under
    (`bound.min_peaks_kw` over the bound's blocks): a valid row, so the LP, the Lagrangian bound and
    relax-and-fix (its free peak level) all start from it. House1's year: LP bound 803.59 ->
    806.33 EUR, from June's and July's evening baths, for 11 s of CPU."""
    n = len(house)
    stamps = house.start_s + house.step_s * np.arange(n)
    year = run_window(stamps, house.pv_w, house.load_w, model.draw_energy_j(house.draw_l), tariff, house.step_s)
    prog = programme(model, year, t_init_c, 0.0, band, tariff, margin_c=0.0)
    floors = min_peaks_kw(prog, bound_blocks(house.start_s, n, house.step_s, tariff.timezone, block_steps),
                          np.full(prog.j, _peak_upper_kw(house, model)), time_limit_s)
    return replace(year, peak_floor_kw=floors)


def _peak_upper_kw(house: HouseholdData, model: TankModel) -> float:
    """No month's peak [kW] can exceed the household's largest load with the element on."""
    return float(np.max(house.load_w) + model.p_w) / 1000.0


def fixed_tax_eur(stamps: np.ndarray, tariff: TariffParams, step_s: float) -> float:
    """The fixed tax (Eq. 3) of the run's covered share of a year, month by month [EUR]."""
    month, _, lengths = local_months(stamps, tariff.timezone)
    covered = float(np.sum(np.bincount(month, minlength=len(lengths)) * step_s / lengths)) / 12.0
    return tariff.fixed_tax_eur_per_year * covered
