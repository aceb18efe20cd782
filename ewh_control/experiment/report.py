"""The experiment's report (paper Sec. 3): tables and figures from runs.csv's rows, beside the paper's.

write_report() is called by ewh_control.experiment.grid at the end of a grid and writes, next to
runs.csv, report.md with the PNGs of ewh_control.experiment.figures (Fig. 2-5 of the paper, the
learning curves and the captured share) and a table of each PPO actor's stochastic online test
year beside its greedy pre-trained actor. The paper shows each house's best t_RBC; here that is
the t_RBC of lowest mean bill per house.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from ewh_control.atomic import write_atomically
from ewh_control.experiment import figures
from ewh_control.experiment.common import (
    LABELS,
    MAIN,
    METRICS,
    SHARE_METRICS,
    YARDSTICK_LABELS,
    captured_pct,
    controller_label,
    fmt,
    house_pearson_r,
    md_table,
    nan_mean,
    yard_label,
)
from ewh_control.experiment.goals import FAMILIES, best_variant, goal_section
from ewh_control.experiment.learner_goals import learner_section
from ewh_sim.household import HouseholdData

# Sec. 3.2: expert PPO's change vs (metric, baseline) in %, averaged over the five houses
PAPER_CHANGE_PCT = {("mmp_kw", "hc"): -16.85, ("mmp_kw", "rbc"): -6.84,
                    ("self_consumption_ratio", "hc"): 192.34, ("self_consumption_ratio", "rbc"): 9.93,
                    ("bill_eur", "hc"): -14.51, ("bill_eur", "rbc"): -4.59, ("bill_eur", "ppo"): -6.68}
PAPER_PEARSON_R = 0.23  # expert PPO, mean over houses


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


# --- Markdown tables ----------------------------------------------------------------------------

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


# --- Yardsticks: the optimum and MPC --------------------------------------------------------

def yardstick_means(frame: pd.DataFrame, best: dict[str, str]) -> pd.DataFrame:
    """Mean bill, MMP and comfort violations per (house, controller) over runs, for HC, best RBC,
    both PPO actors, the shipped learner (online), every MPC forecast and the realised optimum;
    each house's bound and gap."""
    beside = ["shipped", *YARDSTICK_LABELS]
    names = [c for c in ("hc", "rbc", "ppo", "expert_ppo", *beside) if c == "rbc" or (frame.controller == c).any()]
    runs = pd.concat([main_runs(frame, best), frame[frame.controller.isin(beside)]])
    cols = ["bill_eur", "mmp_kw", "comfort_violations"]
    means = runs[runs.controller.isin(names)].astype({c: float for c in cols}).groupby(
        ["house", "controller"])[cols].mean()
    return means.reindex(pd.MultiIndex.from_product([list(dict.fromkeys(frame.house)), names]))


def captured_share_pct(means: pd.DataFrame, house: str, controller: str, metric: str) -> float:
    """100 (HC - X) / (HC - optimum) of `metric`'s means on `house` [%] (common.captured_pct)."""
    return captured_pct(*(means.loc[(house, c), metric] for c in ("hc", controller, "optimum")))


def share_table(means: pd.DataFrame, houses: list[str]) -> tuple[str, dict]:
    """The captured-share table (bill and MMP per controller, per house and the mean over houses)
    and its values [%] {(metric, controller): [per house..., mean]} for the figure."""
    controllers = [c for c in means.index.get_level_values(1).unique() if c not in ("hc", "optimum")]
    values = {}
    for metric in SHARE_METRICS:
        for c in controllers:
            per_house = [captured_share_pct(means, h, c, metric) for h in houses]
            values[(metric, c)] = per_house + [nan_mean(per_house)]
    rows = [[house] + [fmt(values[(m, c)][i], 0) for c in controllers for m in SHARE_METRICS]
            for i, house in enumerate(houses + ["mean"])]
    header = ["house"] + [f"{yard_label(c)} {SHARE_METRICS[m]}" for c in controllers for m in SHARE_METRICS]
    return md_table(header, rows), values


def yardstick_table(means: pd.DataFrame, frame: pd.DataFrame, houses: list[str]) -> str:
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
    return md_table(["house"] + [yard_label(c) for c in controllers] + ["bound [EUR]", "gap [%]"], rows)


def yardstick_sections(out: Path, frame: pd.DataFrame, houses: list[str], best: dict[str, str]) -> list[str]:
    """The report's yardstick sections and share.png; none when the grid ran no optimum."""
    if not (frame.controller == "optimum").any():
        return []
    means = yardstick_means(frame, best)
    table, values = share_table(means, houses)
    figures.share_figure(out / "share.png", values, houses)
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
        "schedule's bill (the larger of its programme's LP relaxation and a Lagrangian bound of "
        "2-day MILPs priced by the LP's duals, ewh_control.planning.bound)." + timing,
        yardstick_table(means, frame, houses),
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
        on = f" on the {v['executor']} executor" if v.get("executor") else ""
        lines.append(f"Grid wall time {v['grid_wall_s']:.0f} s with {v['jobs']} jobs{on}"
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
    houses = {h: houses[h] for h in names}  # the figures show the test houses (held-out: the table)
    best = best_rbc(frame)
    runs = main_runs(frame, best)
    stats = run_stats(runs)
    windows, skipped = figures.example_windows(houses)
    year_house = "house3" if "house3" in houses else names[0]  # the paper's Fig. 3 (its text)
    figures.days_figure(out / "days.png", houses, traces, best, config["band"], windows)
    figures.year_figure(out / "year.png", runs, traces, houses[year_house], best)
    figures.houses_figure(out / "houses.png", stats, names)
    figures.scatter_figure(out / "scatter.png", runs, names)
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
    if (frame.controller == "shipped").any():  # issue #24's goals, test and held-out houses
        versions = out / "versions.json"
        cpu_jobs = json.loads(versions.read_text()).get("job_cpu_s") if versions.exists() else None
        sections.insert(sections.index("## Figures"),
                        learner_section(frame, names, list(config["grid"].get("heldout", [])), cpu_jobs))
    if curves:
        figures.curves_figure(out / "learning.png", curves)
        sections += ["Pre-training learning curves.", "![learning curves](learning.png)"]
    write_atomically(out / "report.md", "\n\n".join(sections) + "\n")
