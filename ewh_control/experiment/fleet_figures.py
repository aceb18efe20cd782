"""The fleet's figures: the feeder's load-duration curve, a winter and a summer day, and the
distributions over houses of bill, MMP and cold draws, per controller."""

from __future__ import annotations

import io
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np

from ewh_control.atomic import write_atomically
from ewh_control.experiment import fleet_houses as fh
from ewh_control.experiment.fleet_sim import CONTROLLERS

LABELS = {"hc": "HC", "rbc13": "RBC (t_RBC = 13 h)", "shipped": "shipped actor (greedy)"}
COLORS = {"hc": "tab:gray", "rbc13": "tab:orange", "shipped": "tab:blue"}
DAYS = (("winter", datetime(2022, 1, 19)), ("summer", datetime(2022, 7, 20)))  # two Wednesdays


def _save(fig, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    write_atomically(path, buf.getvalue())


def day_window(days: int, when: datetime) -> tuple[int, int] | None:
    """Steps of local day `when` in the run, or None if the run does not cover it."""
    start = datetime.fromtimestamp(fh.DEFAULT_START.timestamp(), fh.DEFAULT_START.tzinfo)
    begin = when.replace(tzinfo=start.tzinfo)
    first = round((begin.timestamp() - start.timestamp()) / 900)
    last = round(((begin + timedelta(days=1)).timestamp() - start.timestamp()) / 900)
    return (first, last) if 0 <= first and last <= days * 96 else None


def write_figures(out: Path, run: dict, result: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n, days = result["houses"], result["days"]
    feeder = {c: run["feeder_mw"][c] / 1e6 for c in CONTROLLERS}
    fig, ax = plt.subplots(figsize=(7, 4))
    hours = np.arange(days * 96) / 4.0
    for c in CONTROLLERS:
        ax.plot(hours, np.sort(feeder[c])[::-1], color=COLORS[c],
                label=f"{LABELS[c]}: peak {feeder[c].max():,.0f} kW")
    ax.set(xlabel="hours of the run at or above", ylabel="feeder net power [kW]",
           title=f"Feeder load-duration curve, {n:,} houses, {days} days")
    ax.axhline(0.0, color="black", lw=0.5)
    ax.legend()
    ax.grid(alpha=0.3)
    _save(fig, out / "fleet_load_duration.png")
    plt.close(fig)

    shown = [(name, w) for name, when in DAYS if (w := day_window(days, when)) is not None]
    if not shown:  # a short run: its first day
        shown = [(f"day 1 ({fh.DEFAULT_START.date()})", (0, 96))]
    fig, axes = plt.subplots(1, len(shown), figsize=(6 * len(shown), 4), squeeze=False)
    for ax, (name, (a, b)) in zip(axes[0], shown):
        t = np.arange(b - a) / 4.0
        for c in CONTROLLERS:
            ax.step(t, feeder[c][a:b], where="post", color=COLORS[c], label=LABELS[c])
        when = datetime.fromtimestamp(fh.DEFAULT_START.timestamp() + a * 900, fh.DEFAULT_START.tzinfo)
        ax.set(xlabel="local hours from midnight", ylabel="feeder net power [kW]",
               title=f"{name}: {when:%a %d %b %Y}", xticks=range(0, 25, 3))
        ax.axhline(0.0, color="black", lw=0.5)
        ax.grid(alpha=0.3)
    axes[0][0].legend()
    _save(fig, out / "fleet_days.png")
    plt.close(fig)

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for ax, (metric, label) in zip(axes, (("bill_eur", "bill [EUR]"), ("mmp_kw", "MMP [kW]"),
                                          ("cold_draws", "cold draws [steps]"))):
        values = [run["metrics"][c][metric] for c in CONTROLLERS]
        bins = np.linspace(min(v.min() for v in values), max(v.max() for v in values), 41)
        for c, v in zip(CONTROLLERS, values):
            ax.hist(v, bins=bins, histtype="step", lw=1.5, color=COLORS[c],
                    label=f"{LABELS[c]}: mean {v.mean():.2f}")
        ax.set(xlabel=label, ylabel="houses", title=f"{label} over {n:,} houses")
        ax.legend(fontsize=8)
    _save(fig, out / "fleet_distributions.png")
    plt.close(fig)
