"""The experiment's report (paper Sec. 3): tables and figures from runs.csv's rows, beside the paper's.

write_report() is called by ewh_control.experiment.grid at the end of a grid and writes, next to
runs.csv, report.md with four PNGs:
    days.png    example days: EWH power of HC, best RBC and expert PPO over the net load (Fig. 2)
    year.png    monthly peak, self-consumption ratio and PV/load/DHW of one house (Fig. 3)
    houses.png  MMP, self-consumption ratio and bill per house, spread over runs (Fig. 4)
    scatter.png pre-training final-year vs test mean reward with Pearson's r (Fig. 5)
    learning.png pre-training reward and entropy against simulated years, per actor and seed
    share.png   the share of the HC -> optimum saving each controller captures (bill, MMP)
and a table of each PPO actor's stochastic online test year beside its greedy pre-trained actor.
The paper shows each house's best t_RBC; here that is the t_RBC of lowest mean bill per house.
"""

from __future__ import annotations

import io
import json
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from PIL import Image

from ewh_control.atomic import write_atomically
from ewh_control.experiment.goals import LABELS as GOAL_LABELS
from ewh_control.experiment.goals import FAMILIES, best_variant, captured_pct, goal_section
from ewh_sim.household import HouseholdData
from ewh_sim.load import LOCAL_TZ
from tariff_monitor.tariff import ewh_self_consumption_w

MAIN = ("hc", "rbc", "ppo", "expert_ppo")  # "rbc" is each house's best t_RBC
LABELS = {**GOAL_LABELS, "rbc": "RBC"}  # goals' names; "rbc" here is the best t_RBC row
COLORS = {"hc": "tab:blue", "rbc": "tab:orange", "ppo": "tab:green", "expert_ppo": "tab:red"}
# column -> (heading, scale to the shown unit, decimals)
METRICS = {"mmp_kw": ("MMP [kW]", 1.0, 3),
           "self_consumption_ratio": ("EWH self-consumption [%]", 100.0, 1),
           "bill_eur": ("bill [EUR]", 1.0, 2)}
# Sec. 3.2: expert PPO's change vs (metric, baseline) in %, averaged over the five houses
PAPER_CHANGE_PCT = {("mmp_kw", "hc"): -16.85, ("mmp_kw", "rbc"): -6.84,
                    ("self_consumption_ratio", "hc"): 192.34, ("self_consumption_ratio", "rbc"): 9.93,
                    ("bill_eur", "hc"): -14.51, ("bill_eur", "rbc"): -4.59, ("bill_eur", "ppo"): -6.68}
PAPER_PEARSON_R = 0.23  # expert PPO, mean over houses
EXAMPLE_DAYS = (("first test days", None), ("winter days", (1, 15)), ("spring days", (4, 15)))
WINDOW_DAYS = 3  # as in the paper's Fig. 2
DPI = 100


# --- Numbers --------------------------------------------------------------------------------

def best_rbc(frame: pd.DataFrame) -> dict[str, str]:
    """house -> the RBC controller (rbc10 ...) of lowest mean bill on it."""
    return best_variant(frame, FAMILIES["rbc"])


def main_runs(frame: pd.DataFrame, best: dict[str, str]) -> pd.DataFrame:
    """The rows of the four compared controllers, each house's best RBC renamed "rbc"."""
    is_best = [best.get(h) == c for h, c in zip(frame.house, frame.controller)]
    return pd.concat([frame[frame.controller.isin(MAIN)], frame[is_best].assign(controller="rbc")])


def run_stats(runs: pd.DataFrame) -> pd.DataFrame:
    """mean, std (ddof 1) and count over runs per (house, controller) and for house "mean".

    The "mean" house averages each run over the houses first (run r has seed r on every house),
    so its mean is the mean of the house means and its spread that of whole-grid runs.
    """
    cols = list(METRICS)
    per_house = runs.groupby(["house", "controller"])[cols].agg(["mean", "std", "count"])
    per_run = runs.groupby(["controller", "run"])[cols].mean()
    overall = per_run.groupby("controller").agg(["mean", "std", "count"])
    overall.index = pd.MultiIndex.from_product([["mean"], overall.index], names=["house", "controller"])
    return pd.concat([per_house, overall])


def change_pct(stats: pd.DataFrame, house: str, metric: str, baseline: str) -> float:
    """Expert PPO vs `baseline` on one house: (mean_expert - mean_baseline) / mean_baseline."""
    ours, theirs = (stats.loc[(house, c), (metric, "mean")] for c in ("expert_ppo", baseline))
    return 100.0 * (ours - theirs) / theirs


def nan_mean(values: list[float]) -> float:
    """Mean of the defined values; nan if there are none."""
    values = [v for v in values if not np.isnan(v)]
    return float(np.mean(values)) if values else float("nan")


MIN_RUNS_FOR_R = 3  # two points always lie on a line: r = +-1 says nothing


def pearson_r(x: np.ndarray, y: np.ndarray) -> float:
    """Pearson's r; nan where it is undefined or meaningless (fewer than MIN_RUNS_FOR_R runs, or a
    constant series)."""
    if len(x) < MIN_RUNS_FOR_R or np.std(x) == 0 or np.std(y) == 0:
        return float("nan")
    return float(np.corrcoef(x, y)[0, 1])


def house_pearson_r(runs: pd.DataFrame, controller: str) -> dict[str, float]:
    """Per house, r over runs between pre-training final-year and test mean reward."""
    rows = runs[runs.controller == controller]
    return {h: pearson_r(g.pretrain_final_year_reward_kw.to_numpy(float), g.test_mean_reward_kw.to_numpy(float))
            for h, g in rows.groupby("house", sort=False)}


# --- Markdown tables ----------------------------------------------------------------------------

def md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def fmt(value: float, decimals: int, signed: bool = False) -> str:
    return "–" if np.isnan(value) else f"{value:{'+' if signed else ''}.{decimals}f}"


def controller_label(controller: str, house: str, best: dict[str, str]) -> str:
    if controller != "rbc":
        return LABELS[controller]
    return f"RBC (t_RBC = {best[house][3:]} h)" if house in best else "RBC (best t_RBC per house)"


def metrics_table(stats: pd.DataFrame, houses: list[str], best: dict[str, str]) -> str:
    """Table 1: every metric per house and on average, mean ± std over runs."""
    rows = []
    for house in houses + ["mean"]:
        for c in MAIN:
            cells = []
            for metric, (_, scale, dec) in METRICS.items():
                mean, std, n = stats.loc[(house, c), metric]
                cells.append(fmt(mean * scale, dec) + (f" ± {fmt(std * scale, dec)}" if n > 1 else ""))
            rows.append([house, controller_label(c, house, best), str(int(n))] + cells)
    return md_table(["house", "controller", "runs"] + [m[0] for m in METRICS.values()], rows)


def rbc_table(frame: pd.DataFrame, houses: list[str], best: dict[str, str]) -> str:
    """Mean bill of every t_RBC per house: why each house's RBC is the one shown."""
    rbc = frame[frame.controller.str.match(r"rbc\d")]
    bills = rbc.groupby(["house", "controller"], sort=False)["bill_eur"].mean()
    names = list(dict.fromkeys(rbc.controller))
    rows = [[h] + [fmt(bills[(h, c)], 2) for c in names] + [f"{best[h][3:]} h"] for h in houses]
    return md_table(["house"] + [f"t_RBC = {c[3:]} h" for c in names] + ["best"], rows)


def change_table(stats: pd.DataFrame, houses: list[str]) -> str:
    """Table 2: expert PPO's relative change vs HC, RBC and PPO, per house, mean, paper."""
    rows = []
    for metric, (heading, _, _) in METRICS.items():
        for baseline in ("hc", "rbc", "ppo"):
            per_house = [change_pct(stats, h, metric, baseline) for h in houses]
            paper = PAPER_CHANGE_PCT.get((metric, baseline), float("nan"))
            rows.append([heading.split(" [")[0], LABELS[baseline]]
                        + [fmt(v, 2, signed=True) for v in per_house + [np.mean(per_house), paper]])
    return md_table(["metric", "vs"] + houses + ["mean over houses", "paper"], rows)


def greedy_table(frame: pd.DataFrame, houses: list[str]) -> str:
    """Bill and MMP of each PPO actor's online stochastic test year beside its pre-trained actor
    acting greedily (no learning), mean ± std over runs, per house and averaged as run_stats."""
    rows = []
    for c in ("ppo", "expert_ppo"):
        runs = frame[frame.controller.isin([c, c + "_greedy"])]
        if not (runs.controller == c + "_greedy").any():
            continue
        stats = run_stats(runs)
        for house in houses + ["mean"]:
            cells = []
            for variant in (c, c + "_greedy"):
                for metric in ("bill_eur", "mmp_kw"):
                    mean, std, n = stats.loc[(house, variant), metric]
                    dec = METRICS[metric][2]
                    cells.append(fmt(mean, dec) + (f" ± {fmt(std, dec)}" if n > 1 else ""))
            rows.append([house, LABELS[c], str(int(n))] + cells)
    return md_table(["house", "controller", "runs", "bill [EUR] stochastic, online",
                     "MMP [kW] stochastic, online", "bill [EUR] greedy, pre-trained",
                     "MMP [kW] greedy, pre-trained"], rows)


def pearson_table(runs: pd.DataFrame, houses: list[str]) -> str:
    """Table 3: per-house Pearson r of pre-training vs test reward, its mean, the paper's."""
    rows = []
    for c in ("ppo", "expert_ppo"):
        r = house_pearson_r(runs, c)
        values = [r[h] for h in houses]
        paper = fmt(PAPER_PEARSON_R, 2) if c == "expert_ppo" else "–"
        rows.append([LABELS[c]] + [fmt(v, 2) for v in values + [nan_mean(values)]] + [paper])
    return md_table(["controller"] + houses + ["mean over houses", "paper"], rows)


# --- Figures ----------------------------------------------------------------------------------

def save_png(fig: Figure, path: Path) -> None:
    """Render with Agg in memory and write atomically as a 256-colour palette PNG: these
    flat-colour plots look the same at about a third of the size (they are committed)."""
    rgba = io.BytesIO()
    FigureCanvasAgg(fig)
    fig.savefig(rgba, format="png", dpi=DPI)
    png = io.BytesIO()
    Image.open(rgba).convert("RGB").quantize(256).save(png, format="png", optimize=True)
    write_atomically(path, png.getvalue())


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


def days_figure(path: Path, houses: dict[str, HouseholdData], traces: dict, best: dict[str, str],
                band: dict, windows: list[tuple]) -> None:
    """Fig. 2: per window, the net uncontrollable load (load - PV), when the element of HC, best
    RBC and expert PPO was on (one row each: 2.4 kW step lines would hide one another), and the
    tank's backup temperature in the comfort band."""
    shown = (("hc", "hc", ":"), ("rbc", None, "--"), ("expert_ppo", "expert_ppo", "-"))
    fig = Figure(figsize=(9, 4.2 * len(windows)), layout="constrained")
    axes = fig.subplots(3 * len(windows), 1, gridspec_kw={"height_ratios": [2, 0.8, 1.4] * len(windows)})
    for i, (title, name, k0, n) in enumerate(windows):
        ax_p, ax_u, ax_t = axes[3 * i:3 * i + 3]
        house, part = houses[name], slice(k0, k0 + n)
        step_h = house.step_s / 3600.0
        hours = np.arange(n) * step_h
        net_kw = (house.load_w[part] - house.pv_w[part]) / 1000.0
        ax_p.fill_between(hours, net_kw, step="post", color="0.75")
        ax_p.axhline(0.0, color="black", linewidth=0.6)
        labels = []
        for row, (c, key, style) in enumerate(shown):
            trace = traces[(name, key or best[name])]
            on = np.flatnonzero(trace["p_ewh_w"][part] > 0)
            ax_u.broken_barh([(k * step_h, step_h) for k in on], (row - 0.35, 0.7), color=COLORS[c])
            ax_t.plot(hours, trace["t_backup_c"][part], linestyle=style, color=COLORS[c],
                      label=controller_label(c, name, best))
            labels.append(controller_label(c, name, best))
        for limit, label in ((band["t_min_c"], "T_min"), (band["t_max_c"], "T_max")):
            ax_t.axhline(limit, color="grey", linewidth=0.8, linestyle="--")
            ax_t.annotate(f"{label} {limit:g} C", (1.0, limit), xycoords=("axes fraction", "data"),
                          xytext=(3, 0), textcoords="offset points", va="center", fontsize=7, color="grey")
        start = datetime.fromtimestamp(house.stamp_s(k0), LOCAL_TZ)
        end = start + timedelta(seconds=n * house.step_s - 1)
        ax_p.set_title(f"{name}, {title}: {start:%d %b} - {end:%d %b %Y}", fontsize=10)
        ax_p.set_ylabel("net load\n(load - PV) [kW]")
        ax_u.set_yticks(range(len(shown)), labels, fontsize=7)
        ax_u.set_ylim(len(shown) - 0.5, -0.5)
        ax_u.set_title("element on", fontsize=8, loc="left")
        ax_t.set_ylabel("T_backup [C]")
        ax_t.set_xlabel(f"hours from {start:%d %b %H:%M} local time")
        low, high = ax_t.get_ylim()
        ax_t.set_ylim(low, high + 0.35 * (high - low))  # headroom: the legend sits above the lines
        ax_t.legend(fontsize=7, loc="upper center", ncol=3, frameon=False)
        for ax in (ax_p, ax_u, ax_t):
            ax.set_xlim(0, hours[-1] + step_h)
            ax.set_xticks(np.arange(0, hours[-1] + 1, 12))
    save_png(fig, path)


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
                best: dict[str, str]) -> None:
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
    save_png(fig, path)


def houses_figure(path: Path, stats: pd.DataFrame, houses: list[str]) -> None:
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
    save_png(fig, path)


def scatter_figure(path: Path, runs: pd.DataFrame, houses: list[str]) -> None:
    """Fig. 5: per PPO variant, each run's pre-training final-year vs test mean reward, by house."""
    fig = Figure(figsize=(9, 4), layout="constrained")
    for ax, c in zip(fig.subplots(1, 2, sharey=True), ("ppo", "expert_ppo")):
        rows = runs[runs.controller == c]
        for h in houses:
            g = rows[rows.house == h]
            ax.scatter(g.pretrain_final_year_reward_kw, g.test_mean_reward_kw, s=16, label=h)
            for run, x, y in zip(g.run, g.pretrain_final_year_reward_kw, g.test_mean_reward_kw):
                ax.annotate(str(run), (x, y), fontsize=6, xytext=(2, 2), textcoords="offset points")
        mean_r = nan_mean(list(house_pearson_r(runs, c).values()))
        r_text = (f"mean per-house Pearson r = {mean_r:.2f}" if not np.isnan(mean_r) else
                  f"Pearson r undefined\n(fewer than {MIN_RUNS_FOR_R} runs per house)")
        ax.set_title(f"{LABELS[c]}: {r_text}", fontsize=9)
        ax.set_xlabel("pre-training final-year mean reward [kW]")
        ax.xaxis.set_major_locator(MaxNLocator(4))
    fig.axes[0].set_ylabel("test mean reward [kW]")
    fig.axes[0].legend(fontsize=7)
    save_png(fig, path)


def curves_figure(path: Path, curves: dict[str, dict[str, np.ndarray]]) -> None:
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
    save_png(fig, path)


# --- Yardsticks: the optimum and MPC --------------------------------------------------------

YARDSTICK_LABELS = {"mpc_persistence": "MPC persistence", "mpc_clearsky": "MPC clear-sky",
                    "mpc_perfect": "MPC perfect PV", "optimum": "optimum"}
YARD_COLORS = {"mpc_persistence": "tab:purple", "mpc_clearsky": "tab:brown", "mpc_perfect": "tab:pink"}
SHARE_METRICS = {"bill_eur": "bill", "mmp_kw": "MMP"}


def yardstick_means(frame: pd.DataFrame, best: dict[str, str]) -> pd.DataFrame:
    """Mean bill, MMP and comfort violations per (house, controller) over runs, for HC, best RBC,
    both PPO actors, every MPC forecast and the realised optimum; each house's bound and gap."""
    names = [c for c in ("hc", "rbc", "ppo", "expert_ppo", *YARDSTICK_LABELS)
             if c == "rbc" or (frame.controller == c).any()]
    runs = main_runs(frame, best)
    runs = pd.concat([runs, frame[frame.controller.isin(list(YARDSTICK_LABELS))]])
    cols = ["bill_eur", "mmp_kw", "comfort_violations"]
    means = runs[runs.controller.isin(names)].astype({c: float for c in cols}).groupby(
        ["house", "controller"])[cols].mean()
    return means.reindex(pd.MultiIndex.from_product([list(dict.fromkeys(frame.house)), names]))


def captured_share(means: pd.DataFrame, house: str, controller: str, metric: str) -> float:
    """(HC - X) / (HC - optimum) of `metric` on `house`: the share of the HC -> optimum saving that
    controller X captures (nan where the optimum saves nothing on that metric)."""
    hc, x, opt = (means.loc[(house, c), metric] for c in ("hc", controller, "optimum"))
    return captured_pct(hc, x, opt) / 100.0


def share_table(means: pd.DataFrame, houses: list[str], best: dict[str, str]) -> tuple[str, dict]:
    """The captured-share table (bill and MMP per controller, per house and the mean over houses)
    and its values {(metric, controller): [per house..., mean]} for the figure."""
    controllers = [c for c in means.index.get_level_values(1).unique() if c not in ("hc", "optimum")]
    values = {}
    for metric in SHARE_METRICS:
        for c in controllers:
            per_house = [captured_share(means, h, c, metric) for h in houses]
            values[(metric, c)] = per_house + [nan_mean(per_house)]
    rows = [[house] + [fmt(100 * values[(m, c)][i], 0) for c in controllers for m in SHARE_METRICS]
            for i, house in enumerate(houses + ["mean"])]
    header = ["house"] + [f"{_yard_label(c, best)} {SHARE_METRICS[m]}" for c in controllers for m in SHARE_METRICS]
    return md_table(header, rows), values


def _yard_label(controller: str, best: dict[str, str]) -> str:
    return "best RBC" if controller == "rbc" else YARDSTICK_LABELS.get(controller) or LABELS[controller]


def yardstick_table(means: pd.DataFrame, frame: pd.DataFrame, houses: list[str], best: dict[str, str]) -> str:
    """Bill / MMP / comfort violations of every controller per house, beside the optimum's bound
    and its gap (realised - bound) / realised."""
    controllers = list(means.index.get_level_values(1).unique())
    bound = frame[frame.controller == "optimum_bound"].astype({"bill_eur": float}).set_index("house").bill_eur
    rows = []
    for h in houses:
        cells = []
        for c in controllers:
            bill, mmp, viol = means.loc[(h, c)]
            cells.append("–" if np.isnan(bill) else f"{bill:.2f} / {mmp:.3f} / {viol:.0f}")
        realised = means.loc[(h, "optimum"), "bill_eur"]
        cells += [fmt(bound.get(h, np.nan), 2), fmt(100 * (realised - bound.get(h, np.nan)) / realised, 2)]
        rows.append([h] + cells)
    return md_table(["house"] + [_yard_label(c, best) for c in controllers] + ["bound [EUR]", "gap [%]"], rows)


def share_figure(path: Path, values: dict, houses: list[str], best: dict[str, str]) -> None:
    """The captured share of the HC -> optimum saving per house and on average, bill and MMP."""
    fig = Figure(figsize=(9, 6), layout="constrained")
    controllers = list(dict.fromkeys(c for _, c in values))
    for ax, metric in zip(fig.subplots(2, 1, sharex=True), SHARE_METRICS):
        grouped_bars(ax, houses + ["mean"],
                     {_yard_label(c, best): [100 * v for v in values[(metric, c)]] for c in controllers},
                     colors=[COLORS.get(c, YARD_COLORS.get(c)) for c in controllers])
        ax.axhline(100.0, color="black", linewidth=0.8, linestyle="--")
        low, high = ax.get_ylim()
        ax.set_ylim(low, max(high, 100.0) + 0.25 * (max(high, 100.0) - low))  # room for the legend
        ax.axhline(0.0, color="black", linewidth=0.6)
        ax.set_ylabel(f"{SHARE_METRICS[metric]}: share of the\nHC -> optimum saving [%]")
    fig.axes[0].legend(fontsize=7, ncol=6, loc="upper center")
    fig.suptitle("saving captured, (HC - X) / (HC - optimum); 100 % = the perfect-foresight optimum",
                 fontsize=10)
    save_png(fig, path)


def yardstick_sections(out: Path, frame: pd.DataFrame, houses: list[str], best: dict[str, str]) -> list[str]:
    """The report's yardstick sections and share.png; none when the grid ran no optimum."""
    if not (frame.controller == "optimum").any():
        return []
    means = yardstick_means(frame, best)
    table, values = share_table(means, houses, best)
    share_figure(out / "share.png", values, houses, best)
    mpc = frame[frame.controller.str.startswith("mpc_")]
    timing = ""
    if len(mpc):
        timing = (f" MPC decision time (process CPU, over every decision of these runs): median "
                  f"{mpc.decision_cpu_ms_median.astype(float).median():.1f} ms, p99 up to "
                  f"{mpc.decision_cpu_ms_p99.astype(float).max():.1f} ms.")
    return [
        "## Yardsticks: the perfect-foresight optimum and MPC",
        "Bill [EUR] / MMP [kW] / comfort violations (means over runs; RBC at each house's best t_RBC). "
        "The optimum is the bill-optimal schedule given the whole period's PV, load and draws, run "
        "through the same plant, backup H and meter; the bound is a proven lower bound on any "
        "schedule's bill (the LP relaxation of its programme, ewh_control.planning)." + timing,
        yardstick_table(means, frame, houses, best),
        "## Share of the HC -> optimum saving captured [%]",
        "(HC - X) / (HC - optimum) per house, for the bill and for the MMP, and the mean over houses. "
        "The optimum minimises the bill, not the MMP: a controller can capture more than 100 % of "
        "its MMP saving.",
        table, "![captured share](share.png)"]


# --- The report ---------------------------------------------------------------------------------

def header(out: Path, config: dict) -> str:
    """Preset, grid and (if versions.json is there) wall time and commit."""
    g = config["grid"]
    data = f"first {g['days']} days" if g["days"] else "the whole year"
    lines = [f"# Experiment report: preset `{config['preset']}`", "",
             f"Grid: seeds {', '.join(map(str, g['seeds']))}; houses {', '.join(g['houses'])} "
             f"({data} of each); PPO pre-trained {g['pretrain_years']:g} years on "
             f"`{config['train_house']}`; t_RBC in "
             f"{{{', '.join(f'{t:g}' for t in g['t_rbc_h'])}}} h; comfort band "
             f"{config['band']['t_min_c']:g}-{config['band']['t_max_c']:g} C; capacity price "
             f"{config['tariff']['capacity_price_eur_per_kw_year']:g} EUR/kW."]
    versions = out / "versions.json"
    if versions.exists():
        v = json.loads(versions.read_text())
        runs = len(v.get("invocations_wall_s", [v["grid_wall_s"]]))
        lines.append(f"Grid wall time {v['grid_wall_s']:.0f} s with {v['jobs']} jobs"
                     f"{f' (summed over {runs} invocations: it was resumed)' if runs > 1 else ''}; "
                     f"commit `{v.get('git_commit')}`{' (dirty)' if v.get('git_dirty') else ''}.")
    return "\n".join(lines)


NOTES = """\
How to read the numbers: every run is one test-phase period metered by the tariff monitor's
TariffMeter (Eq. 1-3). A bill over less than 12 months has its capacity fee and fixed tax prorated
to the covered share of a year. Values are means over runs, `±` the sample standard deviation
(HC and RBC are deterministic: one run). The `mean` rows average each run over the houses, then
over the runs. RBC is each house's t_RBC of lowest mean bill. Self-consumption is the share of
the EWH's energy covered by PV surplus (Eq. 6).

Relative change of expert PPO vs a baseline B on a house: (mean_expert - mean_B) / mean_B x 100 %,
with means over runs. `mean over houses` is the mean of the per-house changes (the paper's
"on average over all houses"); `paper` is the paper's value (Sec. 3.2)."""


def write_report(out: Path, rows: list[dict], traces: dict, houses: dict[str, HouseholdData],
                 config: dict, curves: dict[str, dict[str, np.ndarray]] | None = None) -> None:
    """Write report.md and its PNGs into `out` (beside runs.csv); `curves` (grid.learning_curves)
    adds learning.png."""
    frame = pd.DataFrame(rows)
    frame["pretrain_final_year_reward_kw"] = pd.to_numeric(frame.pretrain_final_year_reward_kw,
                                                            errors="coerce")
    names = list(config["grid"]["houses"])
    best = best_rbc(frame)
    runs = main_runs(frame, best)
    stats = run_stats(runs)
    windows, skipped = example_windows(houses)
    year_house = "house3" if "house3" in houses else names[0]  # the paper's Fig. 3 (its text)
    days_figure(out / "days.png", houses, traces, best, config["band"], windows)
    year_figure(out / "year.png", runs, traces, houses[year_house], best)
    houses_figure(out / "houses.png", stats, names)
    scatter_figure(out / "scatter.png", runs, names)
    sections = [
        header(out, config), NOTES,
        "## Metrics per house and on average", metrics_table(stats, names, best),
        "## RBC: mean bill [EUR] per t_RBC", rbc_table(frame, names, best),
        "## Expert PPO's relative change [%]", change_table(stats, names),
        "## Pearson r: pre-training final-year vs test mean reward",
        "Per house over runs (undefined, `–`, with fewer than two runs or a constant reward).",
        pearson_table(runs, names),
        "## Figures",
        "Example days (one house per window, in turn; RBC at its best t_RBC).",
        *(["\n".join(f"- skipped: {s}" for s in skipped)] if skipped else []),
        "![example days](days.png)",
        f"Monthly metrics of {year_house}.", "![test year](year.png)",
        "Per house.", "![per house](houses.png)",
        "Pre-training vs test reward per run (labels: run).", "![reward scatter](scatter.png)",
    ]
    if (frame.controller.str.endswith("_greedy")).any():
        sections[sections.index("## Figures"):sections.index("## Figures")] = [
            "## Stochastic vs greedy policy",
            "The test phase acts with the stochastic policy and keeps learning online, as the paper; "
            "beside it the same pre-trained actor acting greedily (the likelier action, behind the "
            "backup H) without learning, as the agent node runs a checkpoint.",
            greedy_table(frame, names)]
    sections[sections.index("## Figures"):sections.index("## Figures")] = yardstick_sections(
        out, frame, names, best)
    sections.insert(sections.index("## Figures"), goal_section(frame, names))  # issue #15's goals
    if curves:
        curves_figure(out / "learning.png", curves)
        sections += ["Pre-training learning curves.", "![learning curves](learning.png)"]
    write_atomically(out / "report.md", "\n\n".join(sections) + "\n")
