"""The report's figures (paper Sec. 3), drawn from runs.csv's rows and the grid's run-0 traces.

    days.png    example days: net power P_net (Eq. 5) and element state of HC, best RBC and
                expert PPO, and their backup sensor T_b, in the comfort band (Fig. 2)
    year.png    monthly peak, self-consumption ratio and PV/load/DHW of one house (Fig. 3)
    houses.png  MMP, self-consumption ratio and bill per house, spread over runs (Fig. 4)
    scatter.png pre-training final-year vs test mean reward with Pearson's r (Fig. 5)
    learning.png pre-training reward and entropy against simulated years, per actor and seed
    share.png   the share of the HC -> optimum saving each controller captures (bill, MMP)

Each *_figure function returns its Figure after writing the PNG, so tests read what is plotted.
"""

from __future__ import annotations

import io
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from PIL import Image

from ewh_control.atomic import write_atomically
from ewh_control.experiment.common import (
    LABELS,
    MAIN,
    METRICS,
    MIN_RUNS_FOR_R,
    SHARE_METRICS,
    controller_label,
    house_pearson_r,
    nan_mean,
    yard_label,
)
from ewh_sim.household import HouseholdData
from ewh_sim.load import LOCAL_TZ
from tariff_monitor.tariff import ewh_self_consumption_w, net_power_w

COLORS = {"hc": "tab:blue", "rbc": "tab:orange", "ppo": "tab:green", "expert_ppo": "tab:red",
          "shipped": "black"}
YARD_COLORS = {"mpc_persistence": "tab:purple", "mpc_clearsky": "tab:brown", "mpc_perfect": "tab:pink"}
EXAMPLE_DAYS = (("first test days", None), ("winter days", (1, 15)), ("spring days", (4, 15)))
WINDOW_DAYS = 3  # as in the paper's Fig. 2
DPI = 100


def save_png(fig: Figure, path: Path) -> Figure:
    """Render with Agg in memory and write atomically as a 256-colour palette PNG: these
    flat-colour plots look the same at about a third of the size (they are committed)."""
    rgba = io.BytesIO()
    FigureCanvasAgg(fig)
    fig.savefig(rgba, format="png", dpi=DPI)
    png = io.BytesIO()
    Image.open(rgba).convert("RGB").quantize(256).save(png, format="png", optimize=True)
    write_atomically(path, png.getvalue())
    return fig


def local_months(house: HouseholdData) -> np.ndarray:
    """"YYYY-MM" of each step's start in local time (the tariff's months)."""
    stamps = house.start_s + house.step_s * np.arange(len(house))
    return pd.to_datetime(stamps, unit="s", utc=True).tz_convert(LOCAL_TZ).strftime("%Y-%m").to_numpy()


def day_label(month_day: tuple[int, int]) -> str:
    return f"{datetime(2000, *month_day):%d %b}"


def example_windows(houses: dict[str, HouseholdData]) -> tuple[list[tuple], list[str]]:
    """(title, house, first step, steps) of each example window, and a note per skipped one.

    Panel i shows house i (mod the number of houses), as the paper shows one house per window.
    A window starts at local midnight of its day (the first in the data for the first test
    days) and is cut at the end of the data; one whose day is not in the data is skipped.
    """
    names = list(houses)
    windows, skipped = [], []
    for i, (title, month_day) in enumerate(EXAMPLE_DAYS):
        house = houses[names[i % len(names)]]
        first = datetime.fromtimestamp(house.start_s, LOCAL_TZ)
        last = datetime.fromtimestamp(house.stamp_s(len(house)), LOCAL_TZ)
        if month_day is None:
            day = first
        else:
            days = [datetime(y, *month_day, tzinfo=LOCAL_TZ) for y in range(first.year, last.year + 1)]
            day = next((d for d in days if first <= d < last), None)
            if day is None:
                skipped.append(f"{title} ({day_label(month_day)}): not in the data "
                               f"({first:%d %b %Y} to {last - timedelta(seconds=1):%d %b %Y})")
                continue
        k0 = int(np.ceil((day.timestamp() - house.start_s) / house.step_s))
        n = min(round(WINDOW_DAYS * 86400 / house.step_s), len(house) - k0)
        windows.append((title, house.name, k0, n))
    return windows, skipped


def net_power_kw(house: HouseholdData, trace: dict, part: slice) -> np.ndarray:
    """P_net = P_ewh + P_D - P_PV [kW] of each step in `part` (Eq. 5): what the meter bills."""
    return net_power_w(trace["p_ewh_w"][part], house.load_w[part], house.pv_w[part]) / 1000.0


def days_figure(path: Path, houses: dict[str, HouseholdData], traces: dict, best: dict[str, str],
                band: dict, windows: list[tuple]) -> Figure:
    """Fig. 2: per window, the net power P_net (Eq. 5) of HC, best RBC and expert PPO over the
    household's own net load P_D - P_PV, when each one's element was on (one row each: their
    2.4 kW steps can hide one another above), and the backup sensor T_b in the comfort band."""
    shown = (("hc", "hc", ":"), ("rbc", None, "--"), ("expert_ppo", "expert_ppo", "-"))
    fig = Figure(figsize=(9, 4.4 * len(windows)), layout="constrained")
    axes = fig.subplots(3 * len(windows), 1, gridspec_kw={"height_ratios": [2.2, 0.8, 1.2] * len(windows)})
    for i, (title, name, k0, n) in enumerate(windows):
        ax_p, ax_u, ax_t = axes[3 * i:3 * i + 3]
        house, part = houses[name], slice(k0, k0 + n)
        step_h = house.step_s / 3600.0
        hours = np.arange(n) * step_h
        edges = np.arange(n + 1) * step_h
        ax_p.stairs(net_power_w(0.0, house.load_w[part], house.pv_w[part]) / 1000.0, edges, fill=True,
                    color="0.82", label="P_D - P_PV (without the heater)")
        ax_p.axhline(0.0, color="black", linewidth=0.6)
        labels = []
        for row, (c, key, style) in enumerate(shown):
            trace = traces[(name, key or best[name])]
            label = controller_label(c, name, best)
            ax_p.stairs(net_power_kw(house, trace, part), edges, color=COLORS[c], linestyle=style,
                        linewidth=1.0, label=f"P_net, {label}")
            on = np.flatnonzero(trace["p_ewh_w"][part] > 0)
            ax_u.broken_barh([(k * step_h, step_h) for k in on], (row - 0.35, 0.7), color=COLORS[c])
            ax_t.plot(hours, trace["t_backup_c"][part], linestyle=style, color=COLORS[c])  # legend: above
            labels.append(label)
        for limit, label in ((band["t_min_c"], "T_min"), (band["t_max_c"], "T_max")):
            ax_t.axhline(limit, color="grey", linewidth=0.8, linestyle="--")
            ax_t.annotate(f"{label} {limit:g} C", (1.0, limit), xycoords=("axes fraction", "data"),
                          xytext=(3, 0), textcoords="offset points", va="center", fontsize=7, color="grey")
        start = datetime.fromtimestamp(house.stamp_s(k0), LOCAL_TZ)
        end = start + timedelta(seconds=n * house.step_s - 1)
        ax_p.set_title(f"{name}, {title}: {start:%d %b} - {end:%d %b %Y}", fontsize=10)
        ax_p.set_ylabel("net power\nP_net (Eq. 5) [kW]")
        low, high = ax_p.get_ylim()
        ax_p.set_ylim(low, high + 0.3 * (high - low))  # headroom: the legend sits above the lines
        ax_p.legend(fontsize=7, loc="upper center", ncol=2, frameon=False)
        ax_u.set_yticks(range(len(shown)), labels, fontsize=7)
        ax_u.set_ylim(len(shown) - 0.5, -0.5)
        ax_u.set_title("element on", fontsize=8, loc="left")
        ax_t.set_ylabel("T_b, backup sensor\n(mid-height) [C]")
        ax_t.set_xlabel(f"hours from {start:%d %b %H:%M} local time")
        for ax in (ax_p, ax_u, ax_t):
            ax.set_xlim(0, edges[-1])
            ax.set_xticks(np.arange(0, hours[-1] + 1, 12))
    return save_png(fig, path)


MIN_GROUPS_SHOWN = 6


def grouped_bars(ax, groups: list[str], values: dict[str, list[float]],
                 errors: dict[str, list[float]] | None = None, colors: list[str] | None = None) -> None:
    """One bar per series in each group; error bars where given (nan, as for one run: none)."""
    width = 0.8 / len(values)
    x = np.arange(len(groups))
    for i, (label, v) in enumerate(values.items()):
        err = None if errors is None else errors[label]
        ax.bar(x + (i - (len(values) - 1) / 2) * width, v, width, yerr=err, capsize=2, label=label,
               color=None if colors is None else colors[i])
    ax.set_xticks(x, groups)
    pad = max(0.0, (MIN_GROUPS_SHOWN - len(groups)) / 2)  # a month of a short run stays a bar, not a wall
    ax.set_xlim(-0.5 - pad, len(groups) - 0.5 + pad)


def year_figure(path: Path, runs: pd.DataFrame, traces: dict, house: HouseholdData,
                best: dict[str, str]) -> Figure:
    """Fig. 3 for one house: monthly peak (mean ± std over runs), the monthly EWH
    self-consumption ratio (run 0: the grid keeps one trace per controller), and the month's PV
    and load energy and mean hot-water draw."""
    months = local_months(house)
    labels = list(dict.fromkeys(months))
    rows = runs[runs.house == house.name]
    fig = Figure(figsize=(9, 8), layout="constrained")
    ax_peak, ax_sc, ax_in = fig.subplots(3, 1, sharex=True)
    peaks = {LABELS[c]: rows[rows.controller == c][[f"peak_kw_{m}" for m in labels]] for c in MAIN}
    grouped_bars(ax_peak, labels, {k: v.mean().to_numpy() for k, v in peaks.items()},
                 {k: v.std().to_numpy() for k, v in peaks.items()}, [COLORS[c] for c in MAIN])
    ax_peak.set_ylabel("monthly peak [kW]")
    ax_peak.legend(fontsize=7, ncol=4)
    ratios = {}
    for c in MAIN:
        p_w = traces[(house.name, best[house.name] if c == "rbc" else c)]["p_ewh_w"]
        sc_w = ewh_self_consumption_w(p_w, house.load_w, house.pv_w)
        sums = pd.DataFrame({"sc": sc_w, "p": p_w}).groupby(months, sort=False).sum()
        ratios[LABELS[c]] = (100.0 * sums.sc / sums.p).to_numpy()
    grouped_bars(ax_sc, labels, ratios, colors=[COLORS[c] for c in MAIN])
    ax_sc.set_ylabel("EWH self-consumption\n(run 0) [%]")
    kwh = house.step_s / 3.6e6
    inputs = pd.DataFrame({"pv": house.pv_w * kwh, "load": house.load_w * kwh, "draw": house.draw_l,
                           "days": house.step_s / 86400.0}).groupby(months, sort=False).sum()
    grouped_bars(ax_in, labels, {"PV [kWh]": inputs.pv.to_numpy(), "load [kWh]": inputs.load.to_numpy()},
                 colors=["gold", "grey"])
    ax_in.set_ylabel("energy per month [kWh]")
    ax_dhw = ax_in.twinx()
    dhw = (inputs.draw / inputs.days).to_numpy()
    ax_dhw.plot(np.arange(len(labels)), dhw, "k.-", label="DHW [l/day]")
    ax_dhw.set_ylim(0, 1.25 * max(float(np.nanmax(dhw)), 1.0))  # from zero: one month is one dot
    ax_dhw.set_ylabel("hot water [l/day]")
    ax_in.legend(fontsize=7, loc="upper left")
    ax_dhw.legend(fontsize=7, loc="upper right")
    ax_in.tick_params(axis="x", labelrotation=45)
    fig.suptitle(f"{house.name}: test-phase months", fontsize=10)
    return save_png(fig, path)


def houses_figure(path: Path, stats: pd.DataFrame, houses: list[str]) -> Figure:
    """Fig. 4: MMP, self-consumption ratio and bill per house (and their mean), ± std over runs."""
    fig = Figure(figsize=(9, 8), layout="constrained")
    groups = houses + ["mean"]
    for ax, (metric, (heading, scale, _)) in zip(fig.subplots(3, 1, sharex=True), METRICS.items()):
        grouped_bars(ax, groups,
                     {LABELS[c]: [stats.loc[(h, c), (metric, "mean")] * scale for h in groups] for c in MAIN},
                     {LABELS[c]: [stats.loc[(h, c), (metric, "std")] * scale for h in groups] for c in MAIN},
                     [COLORS[c] for c in MAIN])
        ax.set_ylabel(heading)
    fig.axes[0].legend(fontsize=7, ncol=4)
    fig.suptitle("test phase per house (RBC: best t_RBC per house; error bars: std over runs)", fontsize=10)
    return save_png(fig, path)


RUN_LABEL_GAP_PX = 3  # horizontal room kept between two run labels in one row


def scatter_figure(path: Path, runs: pd.DataFrame, houses: list[str]) -> Figure:
    """Fig. 5: per PPO variant, each run's pre-training final-year vs test mean reward, by house.

    Both panels share their axes. A run's agents on every house start from one pre-trained
    agent, so each run is a column of points: its number is written once, above the column, in
    the first row of labels where it overlaps no other (deterministic, no label on a point)."""
    fig = Figure(figsize=(9, 4.4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2, sharex=True, sharey=True)
    for ax, c in zip(axes, ("ppo", "expert_ppo")):
        rows = runs[runs.controller == c]
        for h in houses:
            g = rows[rows.house == h]
            ax.scatter(g.pretrain_final_year_reward_kw, g.test_mean_reward_kw, s=16, label=h)
        mean_r = nan_mean(list(house_pearson_r(runs, c).values()))
        r_text = (f"mean per-house Pearson r = {mean_r:.2f}" if not np.isnan(mean_r) else
                  f"Pearson r undefined\n(fewer than {MIN_RUNS_FOR_R} runs per house)")
        ax.set_title(f"{LABELS[c]}: {r_text}", fontsize=9)
        ax.set_xlabel("pre-training final-year mean reward [kW]")
        ax.xaxis.set_major_locator(MaxNLocator(4))
    axes[0].set_ylabel("test mean reward [kW]")
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside right upper", fontsize=7)
    fig.draw_without_rendering()  # the layout, hence the axes' widths in pixels, is now final
    rows_used = [_label_runs(ax, runs[runs.controller == c]) for ax, c in zip(axes, ("ppo", "expert_ppo"))]
    low, high = axes[0].get_ylim()
    band = 0.055 * max(rows_used) + 0.03  # the axes' top share the label rows take
    axes[0].set_ylim(low, low + (high - low) / (1.0 - band))
    return save_png(fig, path)


def _label_runs(ax, rows: pd.DataFrame) -> int:
    """Write each run's number above its column (in axes fraction from the top, rows 0.055
    apart), each in the first row where it keeps RUN_LABEL_GAP_PX from the labels already there;
    the number of rows used."""
    renderer = ax.figure.canvas.get_renderer()
    columns = rows.groupby("run", sort=True).pretrain_final_year_reward_kw.first().sort_values()
    row_ends: list[float] = []  # right edge [px] of the last label of each row
    for run, x in columns.items():
        text = ax.annotate(str(run), (x, 1.0), xycoords=("data", "axes fraction"), xytext=(0, -3),
                           textcoords="offset points", ha="center", va="top", fontsize=7)
        box = text.get_window_extent(renderer)
        row = next((i for i, end in enumerate(row_ends) if box.x0 >= end + RUN_LABEL_GAP_PX), len(row_ends))
        row_ends[row:row + 1] = [box.x1]
        text.xy = (x, 1.0 - 0.055 * row)
    return max(1, len(row_ends))


def curves_figure(path: Path, curves: dict[str, dict[str, np.ndarray]]) -> Figure:
    """Pre-training learning curves: per-update mean reward (running mean over the last year's
    updates) and policy entropy against simulated years, one line per seed, per PPO actor."""
    fig = Figure(figsize=(9, 6), layout="constrained")
    ax_r, ax_e = fig.subplots(2, 1, sharex=True)
    for c, curve in curves.items():
        years, reward = curve["years"], curve["reward_kw"]
        per_year = max(1, int(np.searchsorted(years, years[0] + 1.0)))  # updates per simulated year
        kernel = np.ones(per_year)
        smooth = np.stack([np.convolve(r, kernel)[:len(r)] / np.minimum(np.arange(1, len(r) + 1), per_year)
                           for r in reward.T], axis=1)
        for seed in range(reward.shape[1]):
            label = LABELS[c] if seed == 0 else None
            ax_r.plot(years, smooth[:, seed], color=COLORS[c], lw=0.8, alpha=0.8, label=label)
            ax_e.plot(years, curve["entropy"][:, seed], color=COLORS[c], lw=0.6, alpha=0.6, label=label)
    ax_r.set_ylabel("mean reward [kW]\n(running mean over 1 year)")
    ax_e.set_ylabel("policy entropy [nat]\n(expert: 0 where H forces u)")
    ax_e.set_xlabel("simulated pre-training years")
    ax_r.legend(fontsize=7)
    fig.suptitle("pre-training learning curves (one line per seed)", fontsize=10)
    return save_png(fig, path)


def share_figure(path: Path, values: dict, houses: list[str]) -> Figure:
    """The captured share [%] of the HC -> optimum saving per house and on average, bill and MMP
    (values as report.share_table gives them)."""
    fig = Figure(figsize=(9, 6), layout="constrained")
    controllers = list(dict.fromkeys(c for _, c in values))
    for ax, metric in zip(fig.subplots(2, 1, sharex=True), SHARE_METRICS):
        grouped_bars(ax, houses + ["mean"],
                     {yard_label(c): values[(metric, c)] for c in controllers},
                     colors=[COLORS.get(c, YARD_COLORS.get(c)) for c in controllers])
        ax.axhline(100.0, color="black", linewidth=0.8, linestyle="--")
        low, high = ax.get_ylim()
        ax.set_ylim(low, max(high, 100.0) + 0.25 * (max(high, 100.0) - low))  # room for the legend
        ax.axhline(0.0, color="black", linewidth=0.6)
        ax.set_ylabel(f"{SHARE_METRICS[metric]}: share of the\nHC -> optimum saving [%]")
    fig.axes[0].legend(fontsize=7, ncol=6, loc="upper center")
    fig.suptitle("saving captured, (HC - X) / (HC - optimum); 100 % = the perfect-foresight optimum",
                 fontsize=10)
    return save_png(fig, path)


