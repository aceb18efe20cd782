"""The bill-optimal heater schedule over a window as a mixed-integer linear programme (HiGHS).

Decision per step k: u_k in {0, 1} (the policy's proposal). The bill terms of Eq. 3 that
control changes are the energy terms (offtake o_k = max(0, P_net,k), Eq. 5, at energy price +
energy tax, injection paid `injection_price_eur_per_kwh`, 0 in the paper) and the capacity fee
(Eq. 2) on each local month's peak p_j = max(floor_j, max_k o_k) (Eq. 1), weighted w_j EUR/kW.
The tank follows ewh_control.planning.model.TankModel; the backup H (Eq. 10) never has to act:
T_b = T - f s stays above T_min + margin, and a heating step starts with T <= T_max (T_b <= T,
so H's upper limit cannot cut the step short either). Solved by scipy.optimize.milp (HiGHS);
the LP relaxation and HiGHS's dual bound are proven lower bounds of this model's optimum.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import Bounds, LinearConstraint, milp
from scipy.sparse import coo_matrix, csr_matrix

from ewh_control.planning.highs import WarmLP, c_stdout_silenced
from ewh_control.planning.model import TankModel
from ewh_sim.comfort import ComfortBand
from tariff_monitor.tariff import TariffParams


@dataclass(frozen=True)
class Window:
    """What the plan knows about the steps ahead (arrays of length N, powers in W)."""

    pv_w: np.ndarray
    load_w: np.ndarray
    e_draw_j: np.ndarray      # heat each step's draw takes out of the tank (TankModel.draw_energy_j)
    month: np.ndarray         # index j of each step's month peak (0..J-1, non-decreasing)
    peak_weight_eur_per_kw: np.ndarray   # w_j
    peak_floor_kw: np.ndarray            # floor_j: 2.5 kW or the month's peak so far

    def __post_init__(self) -> None:
        n = len(self.pv_w)
        if n < 1:
            raise ValueError("the planning window must cover at least one step")
        for name in ("load_w", "e_draw_j", "month"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"window {name} has {len(getattr(self, name))} steps, pv_w has {n}")
        j = int(np.max(self.month)) + 1
        if len(self.peak_weight_eur_per_kw) != j or len(self.peak_floor_kw) != j:
            raise ValueError(f"window needs one peak weight and floor per month ({j})")


@dataclass(frozen=True)
class Plan:
    u: np.ndarray              # int8 schedule, length N
    t_c: np.ndarray            # model mean temperature at the start of steps 0..N
    s_k: np.ndarray            # model stratification at the start of steps 0..N
    cost_eur: float            # the model's bill terms of this schedule (energy + capacity)
    bound_eur: float           # proven lower bound of the model's optimum
    status: str                # "optimal", "time limit" (best schedule found) or "rounded LP"
    solve_s: float
    peaks_kw: np.ndarray       # the solution's month peaks p_j

    @property
    def gap(self) -> float:
        return (self.cost_eur - self.bound_eur) / max(abs(self.cost_eur), 1e-9)


def self_heating_backup_c(model: TankModel, t0_c: float, s0_k: float, e_draw_j, band: ComfortBand,
                          u_first: int | None = None) -> np.ndarray:
    """T_b at the start of steps 0..N when the element heats whenever the model allows it
    (T <= T_max): the highest backup temperature any schedule reaches (the model is monotone)."""
    e = np.asarray(e_draw_j, dtype=float)
    t, s = float(t0_c), float(s0_k)
    out = np.empty(e.size + 1)
    out[0] = t - model.f_top * s
    a, g = model.a, model.gain_k_per_w
    keep, add = model.strat_keep(e), model.strat_draw_k(e)
    heat = model.p_w * model.step_s / model.c_bot_j_per_k
    for k in range(e.size):
        u = (u_first if u_first is not None else float(t <= band.t_max_c)) if k == 0 else float(t <= band.t_max_c)
        t = model.ambient_c + a * (t - model.ambient_c) + g * (u * model.p_w - e[k] / model.step_s)
        s = max(0.0, keep[k] * s + add[k] - u * heat)
        out[k + 1] = t - model.f_top * s
    return out


@dataclass(frozen=True)
class Programme:
    """The window programme in HiGHS's form: min cost x + constant, row_lo <= A x <= row_hi,
    col_lo <= x <= col_hi; columns u (n), T_{k+1} (n), s_{k+1} (n), p_j (J)."""

    cost: np.ndarray
    a: csr_matrix
    row_lo: np.ndarray
    row_hi: np.ndarray
    col_lo: np.ndarray
    col_hi: np.ndarray
    constant: float
    n: int
    j: int

    @property
    def col_blocks(self) -> list[tuple[int, int]]:
        n = self.n
        return [(0, n), (n, 2 * n), (2 * n, 3 * n)]

    @property
    def row_blocks(self) -> list[tuple[int, int]]:
        n = self.n
        return [(0, n), (n, 2 * n), (2 * n, 3 * n), (3 * n, 4 * n - 1), (4 * n - 1, 5 * n - 1)]


def programme(model: TankModel, window: Window, t0_c: float, s0_k: float, band: ComfortBand,
              tariff: TariffParams = TariffParams(), *, margin_c: float = 0.5,
              t_end_min_c: float | None = None, u_first: int | None = None,
              fix_first: int | None = None) -> Programme:
    """The window programme (see plan) as arrays, one row per step in every row block."""
    if tariff.injection_price_eur_per_kwh > tariff.energy_price_eur_per_kwh + tariff.energy_tax_eur_per_kwh:
        raise ValueError("injection_price_eur_per_kwh above the offtake price is not supported")
    n = len(window.pv_w)
    j = len(window.peak_floor_kw)
    m, p_kw, dt = model, model.p_w / 1000.0, model.step_s
    a, g = m.a, m.gain_k_per_w
    t_lo = band.t_min_c + margin_c
    iu, it, is_, ip = 0, n, 2 * n, 3 * n   # offsets: u, T_{k+1} [C], s_{k+1} [K], p_j [kW]
    nv = 3 * n + j
    e = np.asarray(window.e_draw_j, dtype=float)
    k = np.arange(n)
    rows, cols, vals, lows, highs = [], [], [], [], []

    def block(entries, low, high):
        """Rows low <= sum of v x[col] <= high; entries (row index, column, value) per row set."""
        first = sum(len(x) for x in lows)
        for row, col, value in entries:
            rows.append(first + np.asarray(row))
            cols.append(np.asarray(col))
            vals.append(np.broadcast_to(np.asarray(value, dtype=float), np.shape(col)))
        lows.append(np.asarray(low, dtype=float))
        highs.append(np.broadcast_to(np.asarray(high, dtype=float), np.shape(low)))

    inf = np.full(n, np.inf)
    # 1. heat balance: T_{k+1} - a T_k - g P u_k = T_amb (1 - a) - g e_k / dt  (T_0 given)
    rhs = m.ambient_c * (1 - a) - g * e / dt
    rhs[0] += a * t0_c
    block([(k, it + k, 1.0), (k[1:], it + k[1:] - 1, -a), (k, iu + k, -g * m.p_w)], rhs, rhs)
    # 2. stratification (Lindley, relaxed): s_{k+1} - r_k s_k + P dt / C_bot u_k >= q_k
    # (r_k, q_k: what a draw leaves of s and adds to it, TankModel.strat_keep / strat_draw_k)
    rhs = m.strat_draw_k(e)
    keep = m.strat_keep(e)
    rhs[0] += keep[0] * s0_k
    block([(k, is_ + k, 1.0), (k[1:], is_ + k[1:] - 1, -keep[1:]),
           (k, iu + k, m.p_w * dt / m.c_bot_j_per_k)], rhs, inf)
    # 3. backup sensor above T_min + margin at every later step start (T - f s >= t_lo), or, where
    # a draw is too big for that, as high as full heating can keep it
    t_b_floor = np.minimum(t_lo, self_heating_backup_c(model, t0_c, s0_k, e, band, u_first)[1:] - 1e-6)
    block([(k, it + k, 1.0), (k, is_ + k, -m.f_top)], t_b_floor, inf)
    # 4. a heating step starts at T_k <= T_max, T stays below t_hi (the hottest one step of
    # heating makes, or the start): T_k + (t_hi - T_max) u_k <= t_hi (k >= 1)
    t_hi = max(band.t_max_c + m.heat_rise_k, t0_c)
    r1 = np.arange(n - 1)
    block([(r1, it + r1, 1.0), (r1, iu + r1 + 1, t_hi - band.t_max_c)], np.full(n - 1, -np.inf), t_hi)
    # 5. month peaks (Eq. 1), each step's pair (u_k, p_j) in its convex hull:
    # p_j >= max(floor, net0_k) + (max(floor, net0_k + P) - max(floor, net0_k)) u_k
    # (a row per step, so consecutive windows have the same layout; step_up 0 leaves p_j >= floor)
    net0_kw = (np.asarray(window.load_w, dtype=float) - np.asarray(window.pv_w, dtype=float)) / 1000.0
    month = np.asarray(window.month, dtype=int)
    floor = np.maximum(np.asarray(window.peak_floor_kw, dtype=float),
                       np.array([net0_kw[month == i].max(initial=-np.inf) for i in range(j)]))
    base = np.maximum(floor[month], net0_kw)
    step_up = np.maximum(floor[month], net0_kw + p_kw) - base
    block([(k, ip + month, 1.0), (k, iu + k, -step_up)], base, inf)
    lo, hi = np.concatenate(lows), np.concatenate(highs)
    a_matrix = coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(lo.size, nv)).tocsr()

    # Energy terms (Eq. 3) per step are exact and linear in u_k: offtake and injection change by
    # fixed amounts when the element switches on.
    dt_h = dt / 3600.0
    price = tariff.energy_price_eur_per_kwh + tariff.energy_tax_eur_per_kwh
    inj = tariff.injection_price_eur_per_kwh
    d_off = np.maximum(net0_kw + p_kw, 0.0) - np.maximum(net0_kw, 0.0)
    d_inj = np.maximum(-(net0_kw + p_kw), 0.0) - np.maximum(-net0_kw, 0.0)
    cost = np.zeros(nv)
    cost[iu:iu + n] = dt_h * (price * d_off - inj * d_inj)
    cost[ip:ip + j] = window.peak_weight_eur_per_kw
    constant = dt_h * float(np.sum(price * np.maximum(net0_kw, 0.0) - inj * np.maximum(-net0_kw, 0.0)))
    lb = np.zeros(nv)
    ub = np.full(nv, np.inf)
    ub[iu:iu + n] = 1.0
    lb[it:it + n], ub[it:it + n] = -np.inf, t_hi
    lb[ip:ip + j] = floor
    if u_first is not None or fix_first is not None:
        lb[iu] = ub[iu] = float(u_first if u_first is not None else fix_first)
    if t_end_min_c is not None:
        lb[it + n - 1] = t_end_min_c
    return Programme(cost=cost, a=a_matrix, row_lo=lo, row_hi=np.ascontiguousarray(hi), col_lo=lb, col_hi=ub,
                     constant=constant, n=n, j=j)


def plan(model: TankModel, window: Window, t0_c: float, s0_k: float, band: ComfortBand,
         tariff: TariffParams = TariffParams(), *, margin_c: float = 0.5, t_end_min_c: float | None = None,
         integer: bool = True, time_limit_s: float = 60.0, mip_rel_gap: float = 1e-4,
         u_first: int | None = None, integer_steps: int | None = None, warm: WarmLP | None = None,
         fix_first: int | None = None, warm_shift: bool = True) -> Plan:
    """The schedule minimising the model's bill terms over `window` from the state (t0_c, s0_k).

    With `integer`, the first `integer_steps` commands (all by default) are binary and the rest
    relaxed to [0, 1] (relax-and-fix: a cheap lookahead for a committed part). `u_first` fixes
    the first command (the backup H's forced action at the window's start). A draw no schedule
    can keep T_b above T_min + margin for (a bath beyond the bottom layer's reserve) lowers that
    step's floor to what full heating reaches (self_heating_backup_c): the plan heats all it can.
    The LP relaxation is always solved to the end (milliseconds for a day, seconds for a year);
    `time_limit_s` bounds the MILP: on it, HiGHS's best schedule is returned with its proven
    bound; when it found none, the rounded LP relaxation (status "rounded LP") with the LP bound.
    `warm` (LP only) solves through a WarmLP, from the previous window's basis (the MPC, which
    needs u only: that Plan has no model trajectory, t_c and s_k empty, and cost_eur nan;
    `warm_shift` False re-solves the same window). `fix_first` fixes the first command and
    nothing else (the comfort floors stay those of the free programme, unlike `u_first`).
    """
    if not time_limit_s > 0:
        raise ValueError(f"time_limit_s must be > 0 s, got {time_limit_s!r}")
    started = time.perf_counter()
    prog = programme(model, window, t0_c, s0_k, band, tariff, margin_c=margin_c, t_end_min_c=t_end_min_c,
                     u_first=u_first, fix_first=fix_first)
    n, nv, ip = prog.n, prog.cost.size, 3 * prog.n
    if warm is not None and not integer:
        x, fun, status = warm.solve(prog.cost, prog.a, prog.row_lo, prog.row_hi, prog.col_lo, prog.col_hi,
                                    prog.col_blocks, prog.row_blocks, shift=warm_shift)
        if x is None:
            raise ValueError(f"the window programme has no optimal solution (HiGHS: {status})")
        u = x[:n]
        return Plan(u=u, t_c=np.empty(0), s_k=np.empty(0), cost_eur=float("nan"), bound_eur=fun + prog.constant,
                    status="optimal", solve_s=time.perf_counter() - started, peaks_kw=x[ip:])
    bounds = Bounds(prog.col_lo, prog.col_hi)
    constraints = LinearConstraint(prog.a, prog.row_lo, prog.row_hi)
    # HiGHS's presolve costs more than it saves on a day-sized LP (4-5x slower, same optimum)
    lp = milp(prog.cost, integrality=np.zeros(nv), bounds=bounds, constraints=constraints,
              options={"presolve": n > 1000})
    if lp.x is None and lp.status != 2:   # HiGHS's simplex gave up (status unknown): once more the other way
        lp = milp(prog.cost, integrality=np.zeros(nv), bounds=bounds, constraints=constraints,
                  options={"presolve": n <= 1000})
    if lp.status == 2:
        raise ValueError("the window programme is infeasible: no schedule meets the terminal heat "
                         f"t_end_min_c={t_end_min_c!r} C from T = {t0_c:.2f} C")
    if lp.x is None:
        raise RuntimeError(f"HiGHS LP relaxation gave no solution: {lp.message}")
    bound = float(lp.fun) + prog.constant
    status, x = "optimal", lp.x
    if integer:
        left = time_limit_s - (time.perf_counter() - started)
        res = None
        if left > 0:
            n_int = n if integer_steps is None else min(int(integer_steps), n)
            with c_stdout_silenced():
                res = milp(prog.cost, integrality=np.r_[np.ones(n_int), np.zeros(nv - n_int)],
                           bounds=bounds, constraints=constraints,
                           options={"time_limit": left, "mip_rel_gap": mip_rel_gap})
        if res is not None and res.x is not None:
            x = res.x
            status = "optimal" if res.status == 0 else "time limit"
            dual = getattr(res, "mip_dual_bound", None)
            if dual is not None and np.isfinite(dual):
                bound = max(bound, float(dual) + prog.constant)
        else:
            status = "rounded LP"
    u = (x[:n] >= 0.5).astype(np.int8) if integer else x[:n]
    e = np.asarray(window.e_draw_j, dtype=float)
    t, s = model.simulate(t0_c, s0_k, u, e)
    return Plan(u=u, t_c=t, s_k=s, cost_eur=schedule_cost(u, window, tariff, model),
                bound_eur=bound, status=status, solve_s=time.perf_counter() - started,
                peaks_kw=np.asarray(x[ip:ip + prog.j], dtype=float))


def schedule_cost(u, window: Window, tariff: TariffParams, model: TankModel) -> float:
    """The model's bill terms (energy + capacity, Eq. 2-3 without fixed parts) of schedule u."""
    net_kw = (np.asarray(window.load_w) + model.p_w * np.asarray(u, dtype=float) - np.asarray(window.pv_w)) / 1000
    off = np.maximum(net_kw, 0.0)
    dt_h = model.step_s / 3600.0
    energy = (tariff.energy_price_eur_per_kwh + tariff.energy_tax_eur_per_kwh) * off.sum() * dt_h
    injection = tariff.injection_price_eur_per_kwh * np.maximum(-net_kw, 0.0).sum() * dt_h
    peaks = np.array(window.peak_floor_kw, dtype=float)
    np.maximum.at(peaks, np.asarray(window.month, dtype=int), off)
    return float(energy - injection + np.dot(window.peak_weight_eur_per_kw, peaks))


def local_months(stamps_s, timezone: str = "Europe/Brussels") -> tuple[np.ndarray, list[str], np.ndarray]:
    """(month index of each step, "YYYY-MM" labels, each month's true length in s), as the
    TariffMeter books intervals: by the local calendar month of the interval's start."""
    from datetime import datetime
    from zoneinfo import ZoneInfo

    tz = ZoneInfo(timezone)
    stamps = np.asarray(stamps_s, dtype=float)
    keys = np.array([(d.year * 12 + d.month - 1) for d in (datetime.fromtimestamp(s, tz) for s in
                                                             stamps.tolist())])
    uniq, index = np.unique(keys, return_inverse=True)
    labels, lengths = [], []
    for key in uniq:
        y, mo = divmod(int(key), 12)
        start = datetime(y, mo + 1, 1, tzinfo=tz)
        end = datetime(y + (mo + 1) // 12, (mo + 1) % 12 + 1, 1, tzinfo=tz)
        labels.append(f"{y:04d}-{mo + 1:02d}")
        lengths.append(end.timestamp() - start.timestamp())
    return index, labels, np.array(lengths)


def run_window(stamps_s, pv_w, load_w, e_draw_j, tariff: TariffParams, step_s: float) -> Window:
    """The window of a whole metered run: each month's peak weighted as the meter bills it,
    lambda_P x covered_year_fraction / (months metered), floored at peak_floor_kw (Eq. 1-3)."""
    month, labels, lengths = local_months(stamps_s, tariff.timezone)
    if len(labels) > tariff.mmp_window_months:
        raise ValueError(f"the run covers {len(labels)} months; the optimum handles at most "
                         f"{tariff.mmp_window_months} (one MMP window, Eq. 1)")
    counts = np.bincount(month, minlength=len(labels))
    fraction = float(np.sum(counts * step_s / lengths)) / 12.0
    weight = tariff.capacity_price_eur_per_kw_year * fraction / len(labels)
    return Window(pv_w=np.asarray(pv_w, float), load_w=np.asarray(load_w, float),
                  e_draw_j=np.asarray(e_draw_j, float), month=month,
                  peak_weight_eur_per_kw=np.full(len(labels), weight),
                  peak_floor_kw=np.full(len(labels), tariff.peak_floor_kw))
