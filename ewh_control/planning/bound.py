"""A proven lower bound of the window programme tighter than its LP relaxation: Lagrangian
decomposition into day MILPs priced by the LP's duals.

The LP relaxation lets the element heat at a fraction of its power (matching a small PV surplus
exactly), which no relay can: on the shipped houses that alone is 1.5-3 % of the bill. The whole
year as one MILP is out of reach, but it falls apart into days once the few rows that tie a day
to the next (the heat balance and stratification rows of each day's first step) and the month
peak rows (each ties a step to its month's peak p_j) are moved into the objective with
multipliers y (Lagrangian relaxation). For ANY y,

    L(y) = sum_r y_r b_r + sum_days min_{x_d in X_d} (c_d - A_{C,d}^T y) x_d + min_p (w - A_{C,p}^T y) p

is a lower bound of the programme's optimum (weak duality), with b_r the side of row r its
multiplier's sign makes binding and X_d a day's own rows with u binary. With the year LP's optimal
duals, L(y) >= the LP bound (each day's MILP is at least its relaxation, which the LP prices
exactly). Every day MILP's own proven dual bound (HiGHS's mip_dual_bound, whatever its time
limit) is what goes into the sum, so the bound stays proven when HiGHS stops early.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import highspy
import numpy as np
from scipy.sparse import csc_matrix, csr_matrix

from ewh_control.planning.highs import highs_lp
from ewh_control.planning.problem import Programme


@dataclass(frozen=True)
class LagrangianBound:
    bound_eur: float      # L(y) + the programme's constant
    lp_eur: float         # the LP relaxation's optimum + constant (L(y) at the relaxed days)
    blocks: int
    not_optimal: int      # day MILPs stopped by their time limit (their dual bound is used)
    solve_s: float


def _highs(quiet: bool = True) -> highspy.Highs:
    h = highspy.Highs()
    h.setOptionValue("output_flag", not quiet)
    h.setOptionValue("threads", 1)   # one core per house: houses run in parallel (solve_many)
    return h


def _pass(h: highspy.Highs, cost, a: csr_matrix, row_lo, row_hi, col_lo, col_hi, integrality=None) -> None:
    h.passModel(highs_lp(cost, a, row_lo, row_hi, col_lo, col_hi, integrality))


def lp_duals(prog: Programme) -> tuple[float, np.ndarray]:
    """(LP optimum, row duals y) of the programme's relaxation, solved by HiGHS to the end."""
    h = _highs()
    _pass(h, prog.cost, prog.a, prog.row_lo, prog.row_hi, prog.col_lo, prog.col_hi)
    h.run()
    if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
        raise RuntimeError(f"the LP relaxation is not optimal: {h.modelStatusToString(h.getModelStatus())}")
    return float(h.getInfo().objective_function_value), np.asarray(h.getSolution().row_dual)


def lagrangian_bound(prog: Programme, day_of_step: np.ndarray, p_upper_kw: np.ndarray,
                     time_limit_s: float = 5.0, mip_rel_gap: float = 1e-6, integer: bool = True) -> LagrangianBound:
    """L(y*) of the programme (columns u, T, s per step, p_j per month) split into the blocks
    `day_of_step` (non-decreasing block index per step), y* the LP's duals.

    Rows that tie a block to the next are dualised. A month peak p_j is copied into every block
    that has steps of month j: p_j >= p_j^d (dualised with mu_dj = the LP duals of block d's
    peak rows, >= 0) and p_j^d >= each of the block's offtakes, so within a block the peak keeps
    its max structure (a one-block window is the exact MILP). `p_upper_kw` bounds every peak
    from above (the largest net load + the element: no optimum exceeds it), so each peak's own
    minimisation is finite whatever the sign of its price."""
    started = time.perf_counter()
    n, j = prog.n, prog.j
    lp_value, y = lp_duals(prog)
    block = np.asarray(day_of_step, dtype=int)
    col_block = np.concatenate([block, block, block, np.full(j, -1)])   # u, T, s; peaks: -1
    a = prog.a.tocsr()
    row_of = np.repeat(np.arange(a.shape[0]), np.diff(a.indptr))
    blocks_of_entry = col_block[a.indices]
    state = blocks_of_entry >= 0
    first = np.full(a.shape[0], np.iinfo(int).max)
    last = np.full(a.shape[0], np.iinfo(int).min)
    np.minimum.at(first, row_of[state], blocks_of_entry[state])
    np.maximum.at(last, row_of[state], blocks_of_entry[state])
    coupling = first != last                      # rows that tie one block to another
    # L(y) = y b + min (c - A_C^T y) x over the rest; b the row side y's sign makes binding
    y_c = np.where(coupling, y, 0.0)
    lo, hi = prog.row_lo, prog.row_hi
    side = np.where(y_c > 0, lo, np.where(y_c < 0, hi, 0.0))
    if not np.all(np.isfinite(side[y_c != 0])):
        raise RuntimeError("a dualised row has its multiplier on an infinite side")
    reduced = prog.cost - a.T @ y_c
    total = float(np.dot(y_c, side))
    col_lo, col_hi = prog.col_lo.copy(), prog.col_hi.copy()
    col_hi[3 * n:] = np.maximum(p_upper_kw, col_lo[3 * n:])
    # mu_dj: block d's share of month j's peak price (its peak rows' LP duals, >= 0)
    peak_entry = ~state
    mu = np.zeros((block.max() + 1, j))
    np.add.at(mu, (first[row_of[peak_entry]], a.indices[peak_entry] - 3 * n),
              np.maximum(y[row_of[peak_entry]], 0.0) * a.data[peak_entry])
    rest = prog.cost[3 * n:] - mu.sum(axis=0)      # what is left of w_j for p_j itself: a box
    total += float(np.sum(np.where(rest >= 0, rest * col_lo[3 * n:], rest * col_hi[3 * n:])))
    own = ~coupling
    csc = csc_matrix(a[own])
    own_block, own_lo, own_hi = first[own], lo[own], hi[own]
    h = _highs()
    not_optimal = 0
    days = np.unique(block)
    for d in days:
        months = np.unique(
            a.indices[peak_entry][first[row_of[peak_entry]] == d] - 3 * n)
        cols = np.r_[np.flatnonzero(col_block == d), 3 * n + months]
        rows = np.flatnonzero(own_block == d)
        sub = csr_matrix(csc[:, cols][rows])
        cost = np.r_[reduced[np.flatnonzero(col_block == d)], mu[d, months]]
        integrality = np.zeros(cols.size, dtype=bool)
        integrality[: np.count_nonzero(block == d)] = integer      # the block's u come first
        _pass(h, cost, sub, own_lo[rows], own_hi[rows], col_lo[cols], col_hi[cols], integrality)
        h.setOptionValue("time_limit", float(time_limit_s))
        h.setOptionValue("mip_rel_gap", float(mip_rel_gap))
        h.run()
        status = h.getModelStatus()
        info = h.getInfo()
        optimal = status == highspy.HighsModelStatus.kOptimal
        not_optimal += not optimal
        value = float(info.mip_dual_bound) if integer else float(info.objective_function_value)
        if not np.isfinite(value) or not (optimal or integer):
            raise RuntimeError(f"block {d}: HiGHS gave no bound ({h.modelStatusToString(status)})")
        total += value
        h.clearModel()
    return LagrangianBound(bound_eur=total + prog.constant, lp_eur=lp_value + prog.constant, blocks=days.size,
                           not_optimal=not_optimal, solve_s=time.perf_counter() - started)
