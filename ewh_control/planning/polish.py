"""The optimum's closed loop through the plant, and its second pass: binary windows over a schedule.

Both passes of the optimum (ewh_control.planning.optimum) walk the run the same way
(`closed_loop`): at each block start a plan is made from the two-layer plant's real state, its
commands run through the plant with the backup H (Eq. 10) on top, and the next block plans from
where the plant really is, so the model's error never accumulates.

The first pass (relax-and-fix) plans each 4-h block against a relaxed 24-h lookahead and the
year LP's terminal heat. A relaxed lookahead heats at fractions of the element's power (it can
follow any PV surplus), so a block leaves to the next day what an on/off element cannot get from
its PV, and one MILP over a whole week finds schedules 0.5-2.3 % cheaper (docs/planning.md, "Where
the true optimum lies"). The second pass (`polish`) is fix-and-optimise with the first pass as the
rest of the run: each window of `window_steps` (3 days) is a MILP with every command binary, from
the plant's state, and

- it ends with at least the heat and no more stratification than the first pass's commands reach
  from the same state (T >= T^1, s <= s^1 at the window's end), so the first pass's later
  commands stay feasible in the model;
- each month's peak level starts at the larger of the peak so far and what the first pass's rest
  of the month reaches, so the window pays only for a peak it raises above both;
- the first pass's applied commands are HiGHS's first incumbent, so in the model the window's
  plan is never worse than the first pass's.

Only the first `stride_steps` (2 days) are committed; the next window starts there, so a day in
three is planned twice. Where the model is more cautious than the plant (its T_b lower after a
draw, a heating step starting hotter), the window's rows are widened just enough to hold the first
pass's commands (`admit`), which the plant ran. The optimum keeps the second pass only where the
plant agrees: a lower realised bill and no more cold draws (optimum.solve_house).

Measured on the first weeks (`solve_house`, EUR realised): house1 15.61 -> 15.58, house3 17.31 ->
17.02, house4 19.16 -> 18.81 (one MILP over the week in HiGHS: 15.44, 17.02, 18.71); house2's
second pass (32.02 EUR, as the first) had 2 cold draws more and is not kept. About 6 s of CPU a
week.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import highspy
import numpy as np

from ewh_control.planning.highs import highs_lp
from ewh_control.planning.model import TankModel
from ewh_control.planning.problem import Window, programme
from ewh_sim.comfort import ComfortBand, backup_action
from ewh_sim.household import HouseholdData
from ewh_sim.tank import TankParams, TwoLayerTank
from tariff_monitor.tariff import TariffParams


@dataclass(frozen=True)
class LoopTrace:
    """One closed-loop pass: commands per step and the plant's state at every step start."""

    u: np.ndarray            # the plans' commands (int8, n)
    applied: np.ndarray      # after the backup H (int8, n)
    t_mean_c: np.ndarray     # plant mean temperature at the start of steps 0..n [C]
    t_backup_c: np.ndarray   # plant backup sensor at the start of steps 0..n [C]
    off_kw: np.ndarray       # grid offtake per step [kW]
    statuses: dict           # plan status -> number of blocks


# plan_block(lo, hi, t_mean_c, t_backup_c, forced, peak_so_far_kw) -> (commands for lo..hi, status)
PlanBlock = Callable[[int, int, float, float, int | None, np.ndarray], tuple[np.ndarray, str]]


def closed_loop(house: HouseholdData, tank: TankParams, band: ComfortBand, month: np.ndarray,
                peak_floor_kw: np.ndarray, t_init_c: float, starts: list[int], plan_block: PlanBlock,
                progress=None) -> LoopTrace:
    """Plan each block [starts[d], starts[d + 1]) from the plant's state and run it through the
    plant (H on top), the month's realised peak so far tracked for the next plans."""
    n = len(house)
    plant = TwoLayerTank(tank, n=1, t_init_c=t_init_c)
    u = np.zeros(n, dtype=np.int8)
    applied = np.zeros(n, dtype=np.int8)
    t_mean, t_b, off = np.empty(n + 1), np.empty(n + 1), np.empty(n)
    peak_so_far = np.array(peak_floor_kw, dtype=float)
    statuses: dict[str, int] = {}
    blocks = range(len(starts) - 1)
    for d in (progress(blocks, desc=house.name, unit="block") if progress else blocks):
        lo, hi = starts[d], starts[d + 1]
        tb0, tm0 = float(plant.t_backup_c[0]), float(plant.t_mean_c[0])
        forced = 1 if tb0 <= band.t_min_c else (0 if tb0 >= band.t_max_c else None)
        block_u, status = plan_block(lo, hi, tm0, tb0, forced, peak_so_far)
        statuses[status] = statuses.get(status, 0) + 1
        for k in range(lo, hi):
            t_mean[k], t_b[k] = plant.t_mean_c[0], plant.t_backup_c[0]
            u[k] = block_u[k - lo]
            applied[k] = backup_action(plant.t_backup_c, u[k], band)[0]
            p = plant.step(applied[k], min(house.draw_l[k], tank.max_draw_l_per_step)).p_el_w[0]
            off[k] = max(0.0, (house.load_w[k] + p - house.pv_w[k]) / 1000.0)
            peak_so_far[month[k]] = max(peak_so_far[month[k]], off[k])
    t_mean[n], t_b[n] = plant.t_mean_c[0], plant.t_backup_c[0]
    return LoopTrace(u=u, applied=applied, t_mean_c=t_mean, t_backup_c=t_b, off_kw=off, statuses=statuses)


def rest_of_month_peaks(month: np.ndarray, off_kw: np.ndarray) -> np.ndarray:
    """[k] = the largest offtake of steps k..n-1 in step k's month [kW] (0 past the month's end)."""
    out = np.zeros(len(off_kw) + 1)
    for k in range(len(off_kw) - 1, -1, -1):
        out[k] = off_kw[k] if k + 1 == len(off_kw) or month[k + 1] != month[k] else max(off_kw[k], out[k + 1])
    return out


# HiGHS's share of effort on primal heuristics (its default 0.05): a window's schedule is found in
# its first second, the rest of a time limit goes to proving it (house1, house3, house4's first
# weeks: 2 s at 0.5 realise what 5 s at 0.05 do, within 0.1 %; 1 s loses 1.2 % on house4).
HEURISTIC_EFFORT = 0.5


def polish(house: HouseholdData, first: LoopTrace, year: Window, e_draw_j: np.ndarray, tank: TankParams,
           band: ComfortBand, tariff: TariffParams, t_init_c: float, margin_c: float, window_steps: int = 288,
           stride_steps: int = 192, time_limit_s: float = 2.0, mip_rel_gap: float = 1e-3,
           progress=None) -> LoopTrace:
    """The second pass (module docstring): windows of `window_steps` binary commands over the
    first pass `first`, `stride_steps` of each committed through the plant."""
    if not 1 <= stride_steps <= window_steps:
        raise ValueError(f"stride_steps must be in 1..window_steps ({window_steps}), got {stride_steps}")
    model = TankModel.from_params(tank)
    n = len(house)
    month = year.month
    rest_peak = rest_of_month_peaks(month, first.off_kw)
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    h.setOptionValue("time_limit", float(time_limit_s))
    h.setOptionValue("mip_rel_gap", float(mip_rel_gap))
    h.setOptionValue("mip_heuristic_effort", HEURISTIC_EFFORT)

    def plan_block(lo, hi, t_mean_c, t_backup_c, forced, peak_so_far):
        end = min(lo + window_steps, n)
        t0, s0 = model.state_from_readings(t_backup_c, t_mean_c)
        months_here = np.unique(month[lo:end])
        later = np.array([rest_peak[end] if end < n and month[end] == m else 0.0 for m in months_here])
        window = Window(pv_w=house.pv_w[lo:end], load_w=house.load_w[lo:end], e_draw_j=e_draw_j[lo:end],
                        month=np.searchsorted(months_here, month[lo:end]),
                        peak_weight_eur_per_kw=year.peak_weight_eur_per_kw[months_here],
                        peak_floor_kw=np.maximum(peak_so_far[months_here], later))
        prog = programme(model, window, t0, s0, band, tariff, margin_c=margin_c, u_first=forced)
        m = end - lo
        x_inc = incumbent(model, prog, window, t0, s0, first.applied[lo:end], forced)
        if end < n:   # end with no less heat and no more stratification than the first pass's commands
            prog.col_lo[2 * m - 1] = x_inc[2 * m - 1]
            prog.col_hi[3 * m - 1] = x_inc[3 * m - 1]
        row_lo, row_hi, col_lo, col_hi = admit(prog, x_inc)
        integrality = np.r_[np.ones(m, dtype=bool), np.zeros(prog.cost.size - m, dtype=bool)]
        h.clearModel()
        h.passModel(highs_lp(prog.cost, prog.a, row_lo, row_hi, col_lo, col_hi, integrality))
        h.setSolution(x_inc.size, np.arange(x_inc.size, dtype=np.int32), x_inc)
        h.run()
        status = h.getModelStatus()
        x = np.asarray(h.getSolution().col_value)
        solved = status in (highspy.HighsModelStatus.kOptimal, highspy.HighsModelStatus.kTimeLimit)
        if not solved or not h.getSolution().value_valid or float(prog.cost @ x) > float(prog.cost @ x_inc) + 1e-9:
            return x_inc[:hi - lo].astype(np.int8), "kept"
        u = (x[:hi - lo] >= 0.5).astype(np.int8)
        return u, "optimal" if status == highspy.HighsModelStatus.kOptimal else "time limit"

    starts = list(range(0, n, stride_steps)) + [n]
    return closed_loop(house, tank, band, month, year.peak_floor_kw, t_init_c, starts, plan_block, progress)


def incumbent(model: TankModel, prog, window: Window, t0_c: float, s0_k: float, applied: np.ndarray,
              forced: int | None) -> np.ndarray:
    """The window programme's columns (u, T, s, p) under the first pass's applied commands, the
    first one H's action now (`forced`), from the state (t0_c, s0_k): the model's trajectory and
    the month peaks those commands reach."""
    u = np.asarray(applied, dtype=float).copy()
    if forced is not None:
        u[0] = forced
    t, s = model.simulate(t0_c, s0_k, u, window.e_draw_j)
    m = u.size
    x = np.r_[u, t[1:], s[1:], prog.col_lo[3 * m:]]
    peak_rows = slice(4 * m - 1, 5 * m - 1)     # p_j - step_up_k u_k >= base_k, one row per step
    need = prog.row_lo[peak_rows] - (prog.a[peak_rows] @ x - x[3 * m + np.asarray(window.month)])
    np.maximum.at(x[3 * m:], np.asarray(window.month), need)
    return x


def admit(prog, x: np.ndarray, eps: float = 1e-9) -> tuple[np.ndarray, ...]:
    """(row_lo, row_hi, col_lo, col_hi) of the programme widened just enough to hold x: where the
    model is more cautious than the plant the first pass's commands ran through (its T_b lower,
    its heating steps starting hotter), their own values become the limit there."""
    act = prog.a @ x
    return (np.minimum(prog.row_lo, act - eps), np.maximum(prog.row_hi, act + eps),
            np.minimum(prog.col_lo, x - eps), np.maximum(prog.col_hi, x + eps))
