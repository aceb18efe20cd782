"""The report's figures read at a glance for any preset: no statistic from too few runs, no month
stretched over the whole width, no label on another; and they plot what they say (the data of
each plotted artist, not pixels)."""

import itertools

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from ewh_control.experiment import figures, report
from ewh_control.experiment.common import pearson_r
from ewh_control.experiment.figures import MIN_GROUPS_SHOWN, grouped_bars
from ewh_sim.household import HouseholdData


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


# --- What the figures plot, and the captured share's scale ---------------------------------------
OCT_1_LOCAL_MIDNIGHT_S = 1633039200.0  # 2021-10-01 00:00 Europe/Brussels (UTC+2)


def test_days_net_power_panel_is_each_controllers_p_ewh_plus_load_minus_pv(tmp_path):
    """Eq. 5, what the tariff bills: the heater's power is in it, per controller."""
    n = 96
    k = np.arange(n)
    pv = np.where((k > 30) & (k < 70), 3000.0, 0.0)
    load = 300.0 + 10.0 * k
    house = HouseholdData("h", OCT_1_LOCAL_MIDNIGHT_S, pv, load, np.zeros(n))
    on = {"hc": [5, 6], "rbc13": [40, 41, 42], "expert_ppo": [50, 80]}
    traces = {("h", c): {"p_ewh_w": np.isin(k, steps) * 2400.0, "t_backup_c": np.full(n, 50.0)}
              for c, steps in on.items()}
    windows, skipped = figures.example_windows({"h": house})
    assert windows == [("first test days", "h", 0, n)] and len(skipped) == 2
    fig = figures.days_figure(tmp_path / "days.png", {"h": house}, traces, {"h": "rbc13"},
                              {"t_min_c": 45.0, "t_max_c": 55.0}, windows)
    plotted = {p.get_label(): p.get_data() for p in fig.axes[0].patches}
    for c, label in (("hc", "HC"), ("rbc13", "RBC (t_RBC = 13 h)"), ("expert_ppo", "expert PPO")):
        values, edges, _ = plotted[f"P_net, {label}"]
        expected_kw = (np.isin(k, on[c]) * 2400.0 + load - pv) / 1000.0  # by hand
        assert np.array_equal(values, expected_kw), c
        assert np.array_equal(edges, np.arange(n + 1) * 0.25)  # one stair per 15-min step
    household, _, _ = plotted["P_D - P_PV (without the heater)"]
    assert np.array_equal(household, (load - pv) / 1000.0)
    assert (tmp_path / "days.png").read_bytes()[:4] == b"\x89PNG"


def _scatter_runs(x_by_run: dict[int, float]) -> pd.DataFrame:
    rows = [{"controller": c, "house": h, "run": run, "pretrain_final_year_reward_kw": x + 0.01 * (c == "ppo"),
             "test_mean_reward_kw": 0.05 + 0.01 * i + 0.001 * run}
            for c in ("ppo", "expert_ppo") for i, h in enumerate(("h1", "h2")) for run, x in x_by_run.items()]
    return pd.DataFrame(rows)


def test_scatter_panels_share_their_axes_and_run_labels_do_not_overlap(tmp_path):
    # runs 1, 2 and 3 pre-trained to nearly the same reward, runs 10-15 about half a label apart
    # (5 px of a ~330 px panel over ~0.02 kW): their labels would sit on one another
    x_by_run = {0: 0.050, 1: 0.0560, 2: 0.05601, 3: 0.05602, 4: 0.058,
                **{run: 0.0590 + 0.0003 * k for k, run in enumerate(range(10, 16))}}
    runs = _scatter_runs(x_by_run)
    fig = figures.scatter_figure(tmp_path / "scatter.png", runs, ["h1", "h2"])
    ax_ppo, ax_expert = fig.axes
    assert ax_ppo.get_xlim() == ax_expert.get_xlim() and ax_ppo.get_ylim() == ax_expert.get_ylim()
    low, high = ax_ppo.get_xlim()
    assert low < runs.pretrain_final_year_reward_kw.min() and runs.pretrain_final_year_reward_kw.max() < high
    renderer = fig.canvas.get_renderer()
    for ax in (ax_ppo, ax_expert):
        labels = [t for t in ax.texts if t.get_text().isdigit()]
        assert sorted(int(t.get_text()) for t in labels) == list(x_by_run)  # once per run, not per point
        boxes = [t.get_window_extent(renderer) for t in labels]
        assert not any(a.overlaps(b) for a, b in itertools.combinations(boxes, 2))
        assert all(ax.get_window_extent(renderer).contains(b.x0, b.y0) for b in boxes)  # inside the panel
    assert (tmp_path / "scatter.png").read_bytes()[:4] == b"\x89PNG"


def _yard_rows(house, controller, bill, mmp):
    return {"house": house, "controller": controller, "run": 0, "bill_eur": bill, "mmp_kw": mmp,
            "comfort_violations": 0}


def test_report_captured_share_is_percent_of_the_hc_to_optimum_saving(tmp_path):
    rows = []
    for house, (hc, opt, mpc, shipped) in {"h1": ((1000.0, 10.0), (900.0, 5.0), (960.0, 6.0), (950.0, 7.5)),
                                           "h2": ((1000.0, 10.0), (800.0, 10.0), (900.0, 8.0), (850.0, 9.0))}.items():
        rows += [_yard_rows(house, "hc", *hc), _yard_rows(house, "optimum", *opt),
                 _yard_rows(house, "rbc10", *hc), _yard_rows(house, "mpc_persistence", *mpc),
                 _yard_rows(house, "shipped", *shipped), _yard_rows(house, "shipped_greedy", *hc)]
    frame = pd.DataFrame(rows)
    means = report.yardstick_means(frame, report.best_rbc(frame))
    table, values = report.share_table(means, ["h1", "h2"])
    # h1: bill 100 (1000 - 960) / 100 = 40 %, MMP 100 (10 - 6) / 5 = 80 %; h2: bill 50 %, MMP: no
    # saving to capture (optimum = HC) -> undefined; mean over houses: bill 45 %, MMP h1's 80 %
    assert values[("bill_eur", "mpc_persistence")] == [40.0, 50.0, 45.0]
    assert values[("mmp_kw", "mpc_persistence")][0] == 80.0 and np.isnan(values[("mmp_kw", "mpc_persistence")][1])
    assert values[("mmp_kw", "mpc_persistence")][2] == 80.0
    # the shipped learner (online; its greedy rows are not a column): h1 50 / 50 %, h2 75 % / undefined
    assert values[("bill_eur", "shipped")] == [50.0, 75.0, 62.5]
    assert ("bill_eur", "shipped_greedy") not in values
    assert ("| house | best RBC bill | best RBC MMP | shipped bill | shipped MMP | MPC persistence bill | "
            "MPC persistence MMP |") in table
    assert "| h1 | 0 | 0 | 50 | 50 | 40 | 80 |" in table and "| h2 | 0 | – | 75 | – | 50 | – |" in table
    assert "| mean | 0 | 0 | 62 | 50 | 45 | 80 |" in table
    fig = figures.share_figure(tmp_path / "share.png", values, ["h1", "h2"])
    bars = [b.get_height() for b in fig.axes[0].patches]  # bill: best RBC's 3 bars, the shipped's, MPC's
    assert bars == [0.0, 0.0, 0.0, 50.0, 75.0, 62.5, 40.0, 50.0, 45.0]
