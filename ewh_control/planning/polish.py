"""Polishing the optimum's schedule block by block (step 3 of ewh_control.planning.optimum).

Relax-and-fix commits 4 h at a time against a relaxed future, so within each two-day block of
the bound's partition the schedule it leaves is not quite the block's best: solved again as one
MILP, house1's blocks are cheaper by 2.8 EUR a year in the model with the boundary states held.
Each block is planned again from the plant's real state at its start, ending at least as hot
on average as the current schedule leaves it, and played through the plant with the backup H
(Eq. 10) followed by the rest of the current schedule to the run's end. It replaces the block
when the block and the next then cost less (energy, Eq. 3, and the month peaks, Eq. 1-2, of the
whole run) and the whole run has no more cold draws. Cost is judged on two blocks because the
plant is not monotone in its start state: a hotter tank can make H's T_max stop or the cut-out
skip a free PV quarter that a later forced one pays for (judged on its own block, house1's
accepted gains summed to 9.1 EUR and realised 0.6); but not to the end, where the old schedule,
planned for the old state, charges any change for the mismatch until its blocks are planned
again (house1's first 45 days: 3 blocks replaced, 115.63 -> 115.62 EUR, against 20 and 115.20).
Cold draws are counted to the end, so the polished run never has more than its input (judged
with the next block only, house2's polished year had one more). The caller keeps the polished
schedule only when its whole run, realised, is cheaper.
"""

from __future__ import annotations

import numpy as np

from ewh_control.planning.model import TankModel
from ewh_control.planning.problem import Window, plan
from ewh_sim.comfort import ComfortBand, backup_action
from ewh_sim.household import HouseholdData
from ewh_sim.tank import TankParams, TwoLayerTank
from tariff_monitor.tariff import TariffParams


def play(plant: TwoLayerTank, house: HouseholdData, tank: TankParams, band: ComfortBand, u,
         lo: int) -> tuple[np.ndarray, int]:
    """Play commands u from step lo through the plant (advanced), H on top: (offtake [kW] of
    each step, cold draws: steps with a draw while the outlet is below T_min)."""
    off, cold = _play(plant, house, tank, band, u, lo)
    return off, int(cold.sum())


def _play(plant, house, tank, band, u, lo) -> tuple[np.ndarray, np.ndarray]:
    """play's offtake [kW] and cold draw (bool) of each step."""
    off = np.empty(len(u))
    cold = np.zeros(len(u), dtype=bool)
    for i, command in enumerate(u):
        k = lo + i
        out = plant.step(backup_action(plant.t_backup_c, command, band),
                         min(house.draw_l[k], tank.max_draw_l_per_step))
        off[i] = max(0.0, (house.load_w[k] + out.p_el_w[0] - house.pv_w[k]) / 1000.0)
        cold[i] = house.draw_l[k] > 0 and out.t_outlet_c[0] < band.t_min_c
    return off, cold


def _play_blocks(plant, house, tank, band, u, starts, first: int):
    """Play u from block `first` to the run's end: (offtake [kW], cold draws of steps
    starts[first]..; the plant at the start of each block from `first` + 1 on)."""
    offs, colds, states = [], [], []
    for d in range(first, len(starts) - 1):
        lo, hi = int(starts[d]), int(starts[d + 1])
        off, cold = _play(plant, house, tank, band, u[lo:hi], lo)
        offs.append(off)
        colds.append(cold)
        states.append(plant.copy())
    return np.concatenate(offs), np.concatenate(colds), states


def polish(house: HouseholdData, u: np.ndarray, model: TankModel, year: Window, block_of_step: np.ndarray,
           tank: TankParams, band: ComfortBand, tariff: TariffParams, t_init_c: float, margin_c: float,
           time_limit_s: float, mip_rel_gap: float = 1e-5, progress=None) -> tuple[np.ndarray, dict]:
    """(polished schedule, {"blocks", "replaced", "not_optimal"}) of schedule u over the run's
    `year` window, one MILP of `time_limit_s` per block of `block_of_step` (non-decreasing). The
    MILPs close to `mip_rel_gap` (1e-5: a block's gain is cents against its ~20 EUR)."""
    n = len(house)
    u = np.asarray(u, dtype=np.int8).copy()
    dt_h = house.step_s / 3600.0
    price = tariff.energy_price_eur_per_kwh + tariff.energy_tax_eur_per_kwh
    floor = np.asarray(year.peak_floor_kw, dtype=float)
    starts = np.r_[0, np.flatnonzero(np.diff(block_of_step)) + 1, n]
    blocks = range(len(starts) - 1)

    def month_peaks(off: np.ndarray) -> np.ndarray:
        """Each month's peak [kW] of a run's offtake, at least the window's floors (Eq. 1)."""
        p = floor.copy()
        np.maximum.at(p, year.month, off)
        return p

    def cost_eur(off: np.ndarray) -> float:
        """The run's energy (Eq. 3) and capacity fee of its months' peaks (Eq. 1-2), but the fixed tax."""
        return price * float(off.sum()) * dt_h + float(np.dot(year.peak_weight_eur_per_kw, month_peaks(off)))

    # The current run: each step's offtake and cold draw, the plant at each block's start.
    start = TwoLayerTank(tank, n=1, t_init_c=t_init_c)
    off, cold, states = _play_blocks(start.copy(), house, tank, band, u, starts, 0)
    states = [start] + states
    replaced = not_optimal = 0
    for d in (progress(blocks, desc=f"{house.name} polish", unit="block") if progress else blocks):
        lo, hi = int(starts[d]), int(starts[d + 1])
        months = np.unique(year.month[lo:hi])
        others = off.copy()
        others[lo:hi] = 0.0   # the block's months' peaks outside it: the floor its plan prices above
        window = Window(pv_w=house.pv_w[lo:hi], load_w=house.load_w[lo:hi], e_draw_j=year.e_draw_j[lo:hi],
                        month=np.searchsorted(months, year.month[lo:hi]),
                        peak_weight_eur_per_kw=year.peak_weight_eur_per_kw[months],
                        peak_floor_kw=month_peaks(others)[months])
        plant = states[d]
        t_b = float(plant.t_backup_c[0])
        t_m, s0 = model.state_from_readings(t_b, float(plant.t_mean_c[0]))
        try:
            candidate = plan(model, window, t_m, s0, band, tariff, margin_c=margin_c, time_limit_s=time_limit_s,
                             t_end_min_c=None if hi == n else float(states[d + 1].t_mean_c[0]),
                             mip_rel_gap=mip_rel_gap,
                             u_first=1 if t_b <= band.t_min_c else (0 if t_b >= band.t_max_c else None))
        except (ValueError, RuntimeError):   # no schedule reaches the current end heat: keep the block
            continue
        not_optimal += candidate.status != "optimal"
        u_try = u.copy()
        u_try[lo:hi] = candidate.u
        off_tail, cold_tail, states_tail = _play_blocks(plant.copy(), house, tank, band, u_try, starts, d)
        off_try, cold_try = np.r_[off[:lo], off_tail], np.r_[cold[:lo], cold_tail]
        end = int(starts[min(d + 2, len(starts) - 1)])   # the cost: of the block and the next only
        off_near = off.copy()
        off_near[lo:end] = off_try[lo:end]
        if cost_eur(off_near) < cost_eur(off) - 1e-9 and cold_try.sum() <= cold.sum():
            u, off, cold = u_try, off_try, cold_try
            states[d + 1:] = states_tail
            replaced += 1
    return u, {"blocks": len(starts) - 1, "replaced": replaced, "not_optimal": not_optimal}
