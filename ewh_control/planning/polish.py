"""Polishing the optimum's schedule block by block (step 3 of ewh_control.planning.optimum).

Relax-and-fix commits 4 h at a time against a relaxed future, so within each two-day block of
the bound's partition the schedule it leaves is not quite the block's best: solved again as one
MILP, house1's blocks are cheaper by 2.8 EUR a year in the model with the boundary states held.
Each block is planned again from the plant's real state at its start, ending at least as hot
on average as the current schedule leaves it, and played through the plant with the backup H
(Eq. 10) followed by the next block's current schedule: it replaces the block when those two
blocks then cost less (energy, Eq. 3, and any month peak they raise, Eq. 1-2) with no more cold
draws. The next block is judged too because the plant is not monotone in its start state: a
hotter tank can make H's T_max stop or the cut-out skip a free PV quarter that a later forced one
pays for (judged on its own block, house1's accepted gains summed to 9.1 EUR, realised 0.6).
Cold draws are also counted against the input schedule's, summed from the run's start to the
end of the judged blocks: a replacement leaves the block after the next a start that no
comparison saw, where the current schedule can meet a cold draw (judged on the two blocks alone,
house2's polished year had 19 against 18). A plan that runs over that count by less than the
current schedule replaces it at any cost. Counting them to the run's end instead, with the rest of
the current schedule played after the plan, rejects most replacements: that schedule was planned
for the old state, and near T_min a small mismatch in the layers costs it a cold draw until its
own blocks are planned again (house1: 67 blocks replaced, 831.86 EUR, against 104 and 829.72).
The caller keeps the polished schedule only when its whole run, realised, is cheaper with no
more cold draws (house1's year: 832.11 -> 829.72 EUR, 0 cold draws).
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
    off = np.empty(len(u))
    cold = 0
    for i, command in enumerate(u):
        k = lo + i
        out = plant.step(backup_action(plant.t_backup_c, command, band),
                         min(house.draw_l[k], tank.max_draw_l_per_step))
        off[i] = max(0.0, (house.load_w[k] + out.p_el_w[0] - house.pv_w[k]) / 1000.0)
        cold += int(house.draw_l[k] > 0 and out.t_outlet_c[0] < band.t_min_c)
    return off, cold


def replaces(new: tuple[int, int, float], now: tuple[int, int, float]) -> bool:
    """Whether a block's plan replaces its current schedule, each judged on the block and the
    next as (cold draws over the input schedule's count, cold draws, cost [EUR]): fewer over
    the count at any cost, else no more cold draws and cheaper."""
    return new[0] < now[0] or (new[0] == now[0] and new[1] <= now[1] and new[2] < now[2] - 1e-9)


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
    starts = np.r_[0, np.flatnonzero(np.diff(block_of_step)) + 1, n]
    blocks = range(len(starts) - 1)
    peaks = np.array(year.peak_floor_kw, dtype=float)
    plant = TwoLayerTank(tank, n=1, t_init_c=t_init_c)
    cold_input = np.zeros(len(blocks), dtype=int)   # the input schedule's cold draws per block
    for d in blocks:
        off, cold_input[d] = play(plant, house, tank, band, u[starts[d]:starts[d + 1]], int(starts[d]))
        np.maximum.at(peaks, year.month[starts[d]:starts[d + 1]], off)
    allowed = np.cumsum(cold_input)                 # ... summed from the run's start
    plant = TwoLayerTank(tank, n=1, t_init_c=t_init_c)
    cold_so_far = replaced = not_optimal = 0        # cold draws of the polished blocks before d
    for d in (progress(blocks, desc=f"{house.name} polish", unit="block") if progress else blocks):
        lo, hi = int(starts[d]), int(starts[d + 1])
        end = int(starts[min(d + 2, len(starts) - 1)])   # judged with the next block's schedule after it
        months = np.unique(year.month[lo:hi])
        window = Window(pv_w=house.pv_w[lo:hi], load_w=house.load_w[lo:hi], e_draw_j=year.e_draw_j[lo:hi],
                        month=np.searchsorted(months, year.month[lo:hi]),
                        peak_weight_eur_per_kw=year.peak_weight_eur_per_kw[months], peak_floor_kw=peaks[months])

        def cost_eur(off: np.ndarray) -> float:
            """Energy and the capacity fee of the months' peaks (Eq. 1-3) of steps lo..end-1."""
            p = peaks.copy()
            np.maximum.at(p, year.month[lo:end], off)
            return price * float(off.sum()) * dt_h + float(np.dot(year.peak_weight_eur_per_kw, p))

        now = plant.copy()
        off_now, cold_now = play(now, house, tank, band, u[lo:hi], lo)
        chosen, cold_chosen = now, cold_now
        t_end = float(now.t_mean_c[0])
        if end > hi:
            now = now.copy()
            off_next, cold_next = play(now, house, tank, band, u[hi:end], hi)
            off_now, cold_now = np.r_[off_now, off_next], cold_now + cold_next
        t_b = float(plant.t_backup_c[0])
        t_m, s0 = model.state_from_readings(t_b, float(plant.t_mean_c[0]))
        try:
            candidate = plan(model, window, t_m, s0, band, tariff, margin_c=margin_c, time_limit_s=time_limit_s,
                             t_end_min_c=None if hi == n else t_end, mip_rel_gap=mip_rel_gap,
                             u_first=1 if t_b <= band.t_min_c else (0 if t_b >= band.t_max_c else None))
        except (ValueError, RuntimeError):   # no schedule reaches the current end heat: keep the block
            candidate = None
        if candidate is not None:
            not_optimal += candidate.status != "optimal"
            new = plant.copy()
            off_new, cold_new = play(new, house, tank, band, candidate.u, lo)
            after = new.copy()
            off_after, cold_after = play(after, house, tank, band, u[hi:end], hi)
            cap = int(allowed[min(d + 1, len(allowed) - 1)])
            if replaces((max(0, cold_so_far + cold_new + cold_after - cap), cold_new + cold_after,
                         cost_eur(np.r_[off_new, off_after])),
                        (max(0, cold_so_far + cold_now - cap), cold_now, cost_eur(off_now))):
                u[lo:hi] = candidate.u
                replaced += 1
                np.maximum.at(peaks, year.month[lo:hi], off_new)
                chosen, cold_chosen = new, cold_new
        plant = chosen
        cold_so_far += cold_chosen
    return u, {"blocks": len(starts) - 1, "replaced": replaced, "not_optimal": not_optimal}
