"""Redraw a full-grid report's days.png and scatter.png without the grid's work folder.

    python -m ewh_control.experiment.refigure [--report docs/experiment] [--work runs/refigure]
    python -m ewh_control.experiment.refigure --scatter-only    # runs.csv alone: seconds

A fresh clone has the report (runs.csv) but not the grid's work folder (checkpoints, traces):
scatter.png needs runs.csv alone; days.png needs the run-0 traces of HC, each house's best RBC
and expert PPO on the three example houses. HC and RBC are deterministic and re-run in seconds.
Expert PPO is re-trained as the grid trains it, all its seeds in one batch and the test year on
every house (into WORK, resumable; ~35 min on two cores shared with other jobs): seed 0
trained alone learns the same only to rounding (tests/test_ppo.py), and a sampled action
flipped by one float makes another year (its bill 0.2-1.5 % off the report's). Every re-run is
checked against its runs.csv row (bill and MMP to the last bit) before anything is drawn: a
trace that is not the one the report measured is refused (exit 2). Only the two PNGs are
rewritten; the report's text and other figures stay as the grid wrote them.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

import pandas as pd

from ewh_control.experiment import figures, grid
from ewh_control.experiment.report import best_rbc, main_runs
from ewh_control.learning.train import RunSpec, train
from ewh_sim.comfort import ComfortBand
from ewh_sim.datasets import builtin_house
from ewh_sim.tank import TankParams
from tariff_monitor.tariff import TariffParams

PRESET = grid.PRESETS["full"]
CHECKED = ("bill_eur", "mmp_kw")  # what a re-run must reproduce exactly


def _check(frame: pd.DataFrame, house: str, controller: str, row: dict) -> str | None:
    """None if `row` (a re-run's csv_row) equals runs.csv's run-0 row on CHECKED, else why not."""
    (recorded,) = frame[(frame.house == house) & (frame.controller == controller) & (frame.run == 0)].to_dict("records")
    diff = [f"{c} {row[c]!r} vs runs.csv {recorded[c]!r}" for c in CHECKED if row[c] != recorded[c]]
    return f"{house} {controller} run 0: " + ", ".join(diff) if diff else None


def example_traces(frame: pd.DataFrame, work: Path, band: ComfortBand) -> tuple[dict, dict, list[tuple]]:
    """(houses, traces, windows) for days_figure, each trace checked against runs.csv."""
    houses = {h: builtin_house(h) for h in PRESET.houses}
    tariff, tank = TariffParams(), TankParams()
    windows, _ = figures.example_windows(houses)
    shown = list(dict.fromkeys(name for _, name, _, _ in windows))
    best = best_rbc(frame)
    traces, problems = {}, []
    baselines = grid.baseline_traces([houses[h] for h in shown], PRESET, band)
    for h in shown:
        traces[(h, "hc")], traces[(h, best[h])] = baselines[(h, "hc")], baselines[(h, best[h])]
    run_dir = work / "train" / grid.RUN_DIRS["expert_ppo"]
    train(grid.actor_config("expert_ppo", PRESET),
          RunSpec(run_dir=str(run_dir), seeds=PRESET.seeds, test_houses=PRESET.houses, days=PRESET.days))
    for h, run, _, trace, _, _ in grid._ppo_runs(run_dir, PRESET):
        if run == 0 and h in shown:
            traces[(h, "expert_ppo")] = trace
    for (h, c), trace in traces.items():
        row = grid.csv_row(h, c, 0, "", grid.run_metrics(houses[h], trace, band, tariff, tank))
        problems.append(_check(frame, h, c, row))
    problems = [p for p in problems if p]
    if problems:
        raise ValueError("a re-run is not what the report measured: " + "; ".join(problems))
    return houses, traces, windows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m ewh_control.experiment.refigure",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--report", type=Path, default=Path("docs/experiment"), help="report folder with runs.csv")
    p.add_argument("--work", type=Path, default=Path("runs/refigure"), help="re-run traces and checkpoints")
    p.add_argument("--scatter-only", action="store_true", help="redraw scatter.png alone (from runs.csv)")
    args = p.parse_args(argv)
    try:
        frame = pd.read_csv(args.report / "runs.csv")  # pandas 3 parses floats to the last bit
        band = ComfortBand(**json.loads((args.report / "config.json").read_text())["band"])
    except (OSError, ValueError, KeyError, TypeError, pd.errors.ParserError) as err:
        print(f"error: {args.report}: no readable runs.csv and config.json ({err})", file=sys.stderr)
        return 2
    frame["pretrain_final_year_reward_kw"] = pd.to_numeric(frame.pretrain_final_year_reward_kw, errors="coerce")
    names = list(PRESET.houses)
    if sorted(set(frame.house)) != sorted(names) or not (frame.controller == "expert_ppo").any():
        print(f"error: {args.report / 'runs.csv'}: not a full grid's runs (houses {names}, expert_ppo rows)",
              file=sys.stderr)
        return 2
    best = best_rbc(frame)
    figures.scatter_figure(args.report / "scatter.png", main_runs(frame, best), names)
    if args.scatter_only:
        print(f"redrew {args.report / 'scatter.png'}")
        return 0
    try:
        houses, traces, windows = example_traces(frame, args.work, band)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    figures.days_figure(args.report / "days.png", houses, traces, best, asdict(band), windows)
    print(f"redrew {args.report / 'scatter.png'} and {args.report / 'days.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
