"""LPs straight through HiGHS, kept warm between the MPC's rolling windows.

scipy.optimize.milp builds and checks its inputs in Python on every call (about as long as the
simplex itself on a day-sized LP). HiGHS's own Python package (highspy, pinned in
requirements.txt) is driven here directly, and each solve starts from the previous window's
optimal basis shifted by one step: a window a quarter later is the same programme moved along by
one step, so its old basis is nearly optimal.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager

import highspy as highs
import numpy as np
from scipy.sparse import csr_matrix


def highs_lp(cost, a: csr_matrix, row_lo, row_hi, col_lo, col_hi, integrality=None) -> highs.HighsLp:
    """min cost x s.t. row_lo <= a x <= row_hi, col_lo <= x <= col_hi as HiGHS's model (row-wise
    matrix); `integrality` marks integer columns (a MILP)."""
    lp = highs.HighsLp()
    lp.num_col_, lp.num_row_ = a.shape[1], a.shape[0]
    lp.col_cost_, lp.col_lower_, lp.col_upper_ = cost, col_lo, col_hi
    lp.row_lower_, lp.row_upper_ = row_lo, row_hi
    m = lp.a_matrix_
    m.format_ = highs.MatrixFormat.kRowwise
    m.num_col_, m.num_row_ = a.shape[1], a.shape[0]
    m.start_, m.index_, m.value_ = a.indptr, a.indices, a.data
    if integrality is not None:
        lp.integrality_ = [highs.HighsVarType.kInteger if i else highs.HighsVarType.kContinuous
                           for i in integrality]
    return lp


class WarmLP:
    """Solves LPs of a fixed block layout (step-indexed column and row blocks), each from the
    basis of the previous solve shifted one step along every block (when the layout is the same)."""

    def __init__(self) -> None:
        self._h = highs.Highs()
        self._h.setOptionValue("output_flag", False)
        self._h.setOptionValue("presolve", "off")  # 4-5x slower on day-sized LPs, same optimum
        self._basis = None
        self._layout = None
        self.warm_starts = 0

    def solve(self, cost: np.ndarray, a: csr_matrix, row_lo: np.ndarray, row_hi: np.ndarray,
              col_lo: np.ndarray, col_hi: np.ndarray, col_blocks: list[tuple[int, int]],
              row_blocks: list[tuple[int, int]], shift: bool = True) -> tuple[np.ndarray | None, float, str]:
        """(x, objective, HiGHS model status); x is None unless the LP was solved to optimality.
        `*_blocks` are the (start, stop) ranges indexed by step, shifted for the warm start
        (`shift` False: the same window again, e.g. with other bounds, from the basis as it is)."""
        self._h.passModel(highs_lp(cost, a, row_lo, row_hi, col_lo, col_hi))
        layout = (a.shape, tuple(col_blocks), tuple(row_blocks))
        warm = False
        if self._basis is not None and layout == self._layout:
            basis = self._basis
            if shift:
                basis.col_status = _shift(list(basis.col_status), col_blocks)
                basis.row_status = _shift(list(basis.row_status), row_blocks)
            warm = self._h.setBasis(basis) == highs.HighsStatus.kOk
        self._h.run()
        status = self._h.getModelStatus()
        if warm and status != highs.HighsModelStatus.kOptimal:  # HiGHS refused the basis: cold
            self._h.clearSolver()
            self._h.run()
            status = self._h.getModelStatus()
        else:
            self.warm_starts += warm
        if status != highs.HighsModelStatus.kOptimal:
            self._basis = None
            return None, float("nan"), self._h.modelStatusToString(status)
        self._basis, self._layout = self._h.getBasis(), layout
        x = np.asarray(self._h.getSolution().col_value)
        return x, float(self._h.getInfo().objective_function_value), "optimal"


def _shift(status: list, blocks: list[tuple[int, int]]) -> list:
    """Each block's statuses moved one step earlier; the new last step takes the dropped first
    one's status, so every block keeps its number of basic variables (a basis stays a basis)."""
    out = list(status)
    for lo, hi in blocks:
        if hi - lo > 1:
            out[lo:hi] = status[lo + 1:hi] + status[lo:lo + 1]
    return out


@contextmanager
def c_stdout_silenced() -> Iterator[None]:
    """fd 1 to /dev/null for the block: the HiGHS in scipy (1.12, behind scipy.optimize.milp) prints
    "HighsMipSolverData::transformNewIntegerFeasibleSolution tmpSolver.run();" to C stdout during
    MIP solves whatever its output options say (ERGO-Code/HiGHS#2783, fixed upstream after the
    release scipy bundles). Process-wide, so only around a solve."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
