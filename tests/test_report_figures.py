"""The report's figures read at a glance for any preset: no statistic from too few runs, no month
stretched over the whole width."""

import numpy as np
from matplotlib.figure import Figure

from ewh_control.experiment.common import pearson_r
from ewh_control.experiment.figures import MIN_GROUPS_SHOWN, grouped_bars


def test_pearson_r_is_undefined_for_two_runs_and_defined_for_three():
    assert np.isnan(pearson_r(np.array([1.0, 2.0]), np.array([3.0, 1.0])))  # would be -1
    assert np.isnan(pearson_r(np.array([1.0, 2.0, 3.0]), np.array([5.0, 5.0, 5.0])))  # constant
    r = pearson_r(np.array([1.0, 2.0, 3.0]), np.array([1.0, 3.0, 2.0]))
    assert abs(r - 0.5) < 1e-12  # hand computation: cov 0.5 / (var 1 * var 1)


def test_one_month_is_a_bar_not_the_whole_width():
    ax = Figure().subplots()
    grouped_bars(ax, ["2021-10"], {"HC": [4.0], "RBC": [3.5]})
    low, high = ax.get_xlim()
    assert high - low >= MIN_GROUPS_SHOWN
    bars = ax.patches
    assert len(bars) == 2 and all(abs(b.get_width() - 0.4) < 1e-12 for b in bars)
    ax = Figure().subplots()
    grouped_bars(ax, [f"m{i}" for i in range(12)], {"HC": list(range(12))})
    assert ax.get_xlim() == (-0.5, 11.5)  # a full year uses the width as before
