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
    not_optimal: int      # block MILPs stopped by their time limit (their dual bound is used)
    solve_s: float
    split: int = 0        # of those, blocks whose finer split (`split_of_step`) counted instead
    split_gain_eur: float = 0.0   # what the splits added to the bound
    refine_gains_eur: tuple = ()  # of those, what each block solved again at `refine_time_limit_s`
    #                               added to the bound, in the order solved (largest open gap first)

    @property
    def refined(self) -> int:
        return len(self.refine_gains_eur)

    @property
    def refine_gain_eur(self) -> float:
        return float(sum(self.refine_gains_eur))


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


@dataclass(frozen=True)
class _Partition:
    """The programme's rows and prices under one partition of its steps into blocks."""
    block: np.ndarray       # block index of each step
    col_block: np.ndarray   # of each column (u, T, s per step; -1 for the month peaks)
    coupling: np.ndarray    # rows that tie one block to another: dualised
    first: np.ndarray       # each row's (first) block
    dual_term: np.ndarray   # y_r b_r of each dualised row (0 elsewhere), b_r the side y_r binds
    reduced: np.ndarray     # c - A_C^T y
    mu: np.ndarray          # (blocks, months): each block's share of a month peak's price
    months: list            # per block, the months whose peak rows it holds


def _partition(prog: Programme, a: csr_matrix, y: np.ndarray, block: np.ndarray) -> _Partition:
    n, j = prog.n, prog.j
    col_block = np.concatenate([block, block, block, np.full(j, -1)])
    row_of = np.repeat(np.arange(a.shape[0]), np.diff(a.indptr))
    blocks_of_entry = col_block[a.indices]
    state = blocks_of_entry >= 0
    first = np.full(a.shape[0], np.iinfo(int).max)
    last = np.full(a.shape[0], np.iinfo(int).min)
    np.minimum.at(first, row_of[state], blocks_of_entry[state])
    np.maximum.at(last, row_of[state], blocks_of_entry[state])
    coupling = first != last
    y_c = np.where(coupling, y, 0.0)
    side = np.where(y_c > 0, prog.row_lo, np.where(y_c < 0, prog.row_hi, 0.0))
    if not np.all(np.isfinite(side[y_c != 0])):
        raise RuntimeError("a dualised row has its multiplier on an infinite side")
    # mu_dj: block d's share of month j's peak price (its peak rows' LP duals, >= 0)
    peak_entry = ~state
    peak_block, peak_month = first[row_of[peak_entry]], a.indices[peak_entry] - 3 * n
    mu = np.zeros((block.max() + 1, j))
    np.add.at(mu, (peak_block, peak_month), np.maximum(y[row_of[peak_entry]], 0.0) * a.data[peak_entry])
    months = [np.unique(peak_month[peak_block == d]) for d in range(block.max() + 1)]
    return _Partition(block=block, col_block=col_block, coupling=coupling, first=first,
                      dual_term=np.where(y_c != 0, y_c * side, 0.0), reduced=prog.cost - a.T @ y_c, mu=mu,
                      months=months)


def _block_model(prog: Programme, csc: csc_matrix, part: _Partition, d: int):
    """(columns, rows, matrix) of block d's own programme: its steps' u, T, s and the peaks of
    its months, its rows without the dualised ones (so its first state is free)."""
    cols = np.r_[np.flatnonzero(part.col_block == d), 3 * prog.n + part.months[d]]
    rows = np.flatnonzero(~part.coupling & (part.first == d))
    return cols, rows, csr_matrix(csc[:, cols][rows])


def _solve_block(h: highspy.Highs, prog: Programme, csc: csc_matrix, part: _Partition, d: int, cost,
                 col_lo, col_hi, time_limit_s: float, mip_rel_gap: float,
                 integer: bool) -> tuple[float, bool, float]:
    """(proven lower bound of `cost` over block d's own programme, solved to optimality?, the best
    schedule's value HiGHS found: inf if none)."""
    cols, rows, sub = _block_model(prog, csc, part, d)
    integrality = np.zeros(cols.size, dtype=bool)
    integrality[: np.count_nonzero(part.block == d)] = integer      # the block's u come first
    _pass(h, cost, sub, prog.row_lo[rows], prog.row_hi[rows], col_lo[cols], col_hi[cols], integrality)
    h.setOptionValue("time_limit", float(time_limit_s))
    h.setOptionValue("mip_rel_gap", float(mip_rel_gap))
    h.run()
    status = h.getModelStatus()
    info = h.getInfo()
    optimal = status == highspy.HighsModelStatus.kOptimal
    value = float(info.mip_dual_bound) if integer else float(info.objective_function_value)
    feasible = info.primal_solution_status == int(highspy.SolutionStatus.kSolutionStatusFeasible)
    best = float(info.objective_function_value) if optimal or feasible else np.inf
    h.clearModel()
    if not np.isfinite(value) or not (optimal or integer):
        raise RuntimeError(f"block {d}: HiGHS gave no bound ({h.modelStatusToString(status)})")
    return value, optimal, best


def _block_bound(h: highspy.Highs, prog: Programme, csc: csc_matrix, part: _Partition, d: int, col_lo, col_hi,
                 time_limit_s: float, mip_rel_gap: float, integer: bool) -> tuple[float, bool, float]:
    """(proven lower bound of block d's own programme priced by the partition, solved to optimality?,
    the best schedule's value found)."""
    cost = np.r_[part.reduced[np.flatnonzero(part.col_block == d)], part.mu[d, part.months[d]]]
    return _solve_block(h, prog, csc, part, d, cost, col_lo, col_hi, time_limit_s, mip_rel_gap, integer)


def min_peaks_kw(prog: Programme, day_of_step: np.ndarray, p_upper_kw: np.ndarray,
                 time_limit_s: float = 5.0) -> np.ndarray:
    """A proven lower bound of each month's peak p_j [kW] over every schedule the programme
    allows: the largest, over the blocks `day_of_step` of the month, of the least peak the
    block's own programme (first state free, u binary) can keep its steps of that month under.

    Any feasible schedule restricted to a block is feasible in the block's programme, so its
    month peak is at least each block's least one. It is what the relaxation misses: a bath that
    drains a full tank on a summer evening makes the element heat through the evening load (house1's
    July: at least 4.005 kW where the household alone reaches 2.602 and the year LP heats
    fractionally to 3.401). Raised to it, the peak's floor is a valid row of the programme, so
    its LP and Lagrangian bounds rise and the relax-and-fix blocks know the level is free. A
    block whose MILP HiGHS cannot close yields its proven dual bound. Most blocks are solved at
    once: a schedule at the floor (the household's own peak) exists, so the floor is optimal."""
    n = prog.n
    block = np.asarray(day_of_step, dtype=int)
    a = prog.a.tocsr()
    part = _partition(prog, a, np.zeros(a.shape[0]), block)
    col_hi = prog.col_hi.copy()
    col_hi[3 * n:] = np.maximum(p_upper_kw, prog.col_lo[3 * n:])
    csc = csc_matrix(a)
    h = _highs()
    floors = prog.col_lo[3 * n:].copy()
    for d in np.unique(block):
        for i, month in enumerate(part.months[d]):
            cost = np.zeros(np.count_nonzero(part.col_block == d) + len(part.months[d]))
            cost[cost.size - len(part.months[d]) + i] = 1.0
            value = _solve_block(h, prog, csc, part, d, cost, prog.col_lo, col_hi, time_limit_s, 1e-6, True)[0]
            floors[month] = max(floors[month], value)
    return floors


def lagrangian_bound(prog: Programme, day_of_step: np.ndarray, p_upper_kw: np.ndarray,
                     time_limit_s: float = 5.0, mip_rel_gap: float = 1e-6, integer: bool = True,
                     split_of_step: np.ndarray | None = None, refine_blocks: int = 0,
                     refine_time_limit_s: float = 30.0) -> LagrangianBound:
    """L(y*) of the programme (columns u, T, s per step, p_j per month) split into the blocks
    `day_of_step` (non-decreasing block index per step), y* the LP's duals.

    Rows that tie a block to the next are dualised. A month peak p_j is copied into every block
    that has steps of month j: p_j >= p_j^d (dualised with mu_dj = the LP duals of block d's
    peak rows, >= 0) and p_j^d >= each of the block's offtakes, so within a block the peak keeps
    its max structure (a one-block window is the exact MILP). `p_upper_kw` bounds every peak
    from above (the largest net load + the element: no optimum exceeds it), so each peak's own
    minimisation is finite whatever the sign of its price.

    `split_of_step`, a finer partition (each of its blocks inside one of `day_of_step`'s): a
    block whose MILP stops at its time limit is also solved as its finer blocks, the rows between
    them dualised with the same y*. That is the bound of another partition (a block split, the
    rest unchanged), so the block counts the larger of the two: a long block whose MILP HiGHS
    cannot close in time costs no more than the short blocks it is made of (an exact long
    block is never below them, by weak duality)."""
    started = time.perf_counter()
    n = prog.n
    block = np.asarray(day_of_step, dtype=int)
    if split_of_step is not None and np.any(np.diff(split_of_step)[np.diff(block) > 0] == 0):
        raise ValueError("split_of_step must refine day_of_step: one of its blocks spans two of day_of_step's")
    lp_value, y = lp_duals(prog)
    a = prog.a.tocsr()
    coarse = _partition(prog, a, y, block)
    fine = None if split_of_step is None else _partition(prog, a, y, np.asarray(split_of_step, dtype=int))
    col_lo, col_hi = prog.col_lo.copy(), prog.col_hi.copy()
    col_hi[3 * n:] = np.maximum(p_upper_kw, col_lo[3 * n:])
    # L(y) = y b + min (c - A_C^T y) x over the rest; what is left of w_j for p_j itself: a box
    rest = prog.cost[3 * n:] - coarse.mu.sum(axis=0)
    total = float(coarse.dual_term.sum())
    total += float(np.sum(np.where(rest >= 0, rest * col_lo[3 * n:], rest * col_hi[3 * n:])))
    csc = csc_matrix(a)
    h = _highs()
    not_optimal = split_blocks = 0
    gain = 0.0
    days = np.unique(coarse.block)
    args = (col_lo, col_hi, time_limit_s, mip_rel_gap, integer)
    open_eur = {}   # stopped block -> its best schedule's value minus what it proves
    for d in days:
        value, optimal, best = _block_bound(h, prog, csc, coarse, d, *args)
        not_optimal += not optimal
        if not optimal and fine is not None:
            inner = fine.coupling & ~coarse.coupling & (coarse.first == d)   # rows between its finer blocks
            split_value = float(fine.dual_term[inner].sum()) + sum(
                _block_bound(h, prog, csc, fine, s, *args)[0] for s in np.unique(fine.block[coarse.block == d]))
            if split_value > value:
                split_blocks += 1
                gain += split_value - value
                value = split_value
        if not optimal:
            open_eur[d] = (best - value, value)
        total += value
    refined = sorted(open_eur, key=lambda d: -open_eur[d][0])[:max(refine_blocks, 0)]
    gains = tuple(max(_block_bound(h, prog, csc, coarse, d, col_lo, col_hi, refine_time_limit_s, mip_rel_gap,
                                   integer)[0] - open_eur[d][1], 0.0) for d in refined)
    return LagrangianBound(bound_eur=total + sum(gains) + prog.constant, lp_eur=lp_value + prog.constant,
                           blocks=days.size, not_optimal=not_optimal, solve_s=time.perf_counter() - started,
                           split=split_blocks, split_gain_eur=gain, refine_gains_eur=gains)
