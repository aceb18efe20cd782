"""Ablation table of trainer runs: bill, MMP and comfort vs HC per variant, over seeds.

Each RUN_DIR is one `python -m ewh_control.learning.train` run (one variant, several seeds, the
same test houses); its results.json holds per (seed, house) the stochastic online test year
(`ppo`), the pre-trained actor acting greedily (`ppo_greedy`, when recorded) and HC. Per seed the
change vs HC, (x - x_HC) / x_HC in %, is averaged over the houses; the table gives the mean over
seeds, min..max, and pre-training's last-year entropy: over all states (the expert's forced
states count 0), over the states the backup H leaves free, and the share H forces.

Comfort (issue #24; runs that recorded it): cold-draw steps (`comfort_violations`: a draw while
the outlet is below T_min) and litres drawn below 40 C, each the sum over the houses of the mean
over seeds, against HC's, and how many houses have more cold-draw steps (mean over seeds) than HC.
With --yardsticks RUNS_CSV (docs/experiment/runs.csv, full test years only) a second table gives
the share of the HC -> optimum saving captured (bill, MMP; mean over houses of the per-house
share of the mean over seeds) and on how many houses the mean bill / MMP is below both the best
RBC's and MPC's.

Usage: .venv/bin/python bench/learner_ablation.py RUN_DIR [RUN_DIR ...] [--yardsticks RUNS_CSV]
"""

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

POLICIES = ("ppo", "ppo_greedy")


def per_seed_change(results: dict, policy: str, metric: str) -> dict[int, float]:
    """seed -> mean over its houses of 100 (policy - HC) / HC."""
    out: dict[int, list[float]] = {}
    for a in results["agents"]:
        if policy in a:
            out.setdefault(a["seed"], []).append(100 * (a[policy][metric] - a["hc"][metric]) / a["hc"][metric])
    return {s: float(np.mean(v)) for s, v in out.items()}


def per_house_mean(results: dict, policy: str, metric: str) -> dict[str, float]:
    """house -> mean over seeds of the policy's metric (HC: its one value)."""
    out: dict[str, list[float]] = {}
    for a in results["agents"]:
        if policy in a and metric in a[policy]:
            out.setdefault(a["house"], []).append(a[policy][metric])
    return {h: float(np.mean(v)) for h, v in out.items()}


def cell(values: list[float]) -> str:
    if not values:
        return "–"
    return f"{np.mean(values):+.2f} ({min(values):+.1f}..{max(values):+.1f})"


def comfort_cell(results: dict, policy: str) -> str:
    """'cold steps / HC's, houses above HC, litres below 40 C / HC's' or – if not recorded."""
    cold = per_house_mean(results, policy, "comfort_violations")
    hc = per_house_mean(results, "hc", "comfort_violations")
    if not cold:
        return "–"
    litres, hc_l = per_house_mean(results, policy, "cold_draw_l"), per_house_mean(results, "hc", "cold_draw_l")
    above = sum(cold[h] > hc[h] for h in cold)
    return (f"{sum(cold.values()):.0f} / {sum(hc.values()):.0f}, {above} of {len(cold)} > HC, "
            f"{sum(litres.values()):.0f} / {sum(hc_l.values()):.0f} L")


def read_yardsticks(path: Path) -> dict[str, dict[str, dict[str, float]]]:
    """house -> {"optimum", "best" (the lower of best RBC and MPC, per metric)} -> metric -> value."""
    rows = list(csv.DictReader(path.open()))
    out: dict[str, dict[str, dict[str, float]]] = {}
    for house in sorted({r["house"] for r in rows}):
        mine = [r for r in rows if r["house"] == house]
        pick = [r for r in mine if r["controller"].startswith(("rbc", "mpc"))]
        optimum = [r for r in mine if r["controller"] == "optimum"]
        if not pick or not optimum:
            continue
        out[house] = {"optimum": {m: float(optimum[0][m]) for m in ("bill_eur", "mmp_kw")},
                      "best": {m: min(float(r[m]) for r in pick) for m in ("bill_eur", "mmp_kw")}}
    return out


def yardstick_cells(results: dict, policy: str, yard: dict) -> list[str]:
    cells = []
    for metric in ("bill_eur", "mmp_kw"):
        x, hc = per_house_mean(results, policy, metric), per_house_mean(results, "hc", metric)
        houses = [h for h in x if h in yard]
        if not houses:
            return ["–"] * 4
        share = [100 * (hc[h] - x[h]) / (hc[h] - yard[h]["optimum"][metric]) for h in houses]
        below = sum(x[h] < yard[h]["best"][metric] for h in houses)
        cells += [f"{np.mean(share):.0f}", f"{below} of {len(houses)}"]
    return cells


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dirs", nargs="+", type=Path)
    p.add_argument("--yardsticks", type=Path, default=None,
                   help="runs.csv of the experiment grid (optimum, RBC, MPC per house)")
    args = p.parse_args(argv)
    loaded = []
    for run_dir in args.run_dirs:
        path = run_dir / "results.json"
        if not path.exists():
            print(f"{path}: missing (run not finished)", file=sys.stderr)
            continue
        loaded.append((run_dir, json.loads(path.read_text())))
    print("| variant | actor | seeds | bill vs HC [%] | MMP vs HC [%] | greedy bill vs HC [%] "
          "| greedy MMP vs HC [%] | cold-draw steps online / HC, houses above HC, L below 40 C "
          "| the same, greedy | entropy, last pre-training year: all / free states | forced share |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for run_dir, r in loaded:
        cells = [cell(list(per_seed_change(r, policy, m).values()))
                 for policy in POLICIES for m in ("bill_eur", "mmp_kw")]
        cells += [comfort_cell(r, policy) for policy in POLICIES]
        last = r["pretrain_update_stats_last_year"]
        free = f"{np.nanmean(last['free_entropy']):.2f}" if "free_entropy" in last else "–"
        forced = f"{np.nanmean(last['forced_frac']):.2f}" if "forced_frac" in last else "–"
        seeds = len({a["seed"] for a in r["agents"]})
        print(f"| {run_dir.name} | {r['actor']} | {seeds} | " + " | ".join(cells)
              + f" | {np.mean(last['entropy']):.2f} / {free} | {forced} |")
    if args.yardsticks is not None:
        yard = read_yardsticks(args.yardsticks)
        print()
        print("| variant | online: bill saving captured [%] | bill < best RBC and MPC | MMP saving "
              "captured [%] | MMP < best RBC and MPC | greedy: bill captured [%] | bill < best "
              "| MMP captured [%] | MMP < best |")
        print("|---|---|---|---|---|---|---|---|---|")
        for run_dir, r in loaded:
            cells = [c for policy in POLICIES for c in yardstick_cells(r, policy, yard)]
            print(f"| {run_dir.name} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
