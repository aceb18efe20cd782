"""What the goal table, the report's tables and its figures share, one definition each: the
controllers' names, the metrics shown, the captured share and the number helpers."""

from __future__ import annotations

import numpy as np
import pandas as pd

MAIN = ("hc", "rbc", "ppo", "expert_ppo")  # the compared four; "rbc" is each house's best t_RBC
LABELS = {"expert_ppo": "expert PPO", "ppo": "PPO", "expert_ppo_greedy": "expert PPO, greedy",
          "ppo_greedy": "PPO, greedy", "hc": "HC", "optimum": "optimum", "rbc": "RBC",
          "shipped": "shipped", "shipped_greedy": "shipped, greedy"}
YARDSTICK_LABELS = {"mpc_persistence": "MPC persistence", "mpc_clearsky": "MPC clear-sky",
                    "mpc_perfect": "MPC perfect PV", "optimum": "optimum"}
# column -> (heading, scale to the shown unit, decimals)
METRICS = {"mmp_kw": ("MMP [kW]", 1.0, 3),
           "self_consumption_ratio": ("EWH self-consumption [%]", 100.0, 1),
           "bill_eur": ("bill [EUR]", 1.0, 2)}
SHARE_METRICS = {"bill_eur": "bill", "mmp_kw": "MMP"}  # the captured share's metrics
MIN_RUNS_FOR_R = 3  # two points always lie on a line: r = +-1 says nothing


def captured_pct(hc: float, x: float, optimum: float) -> float:
    """Share [%] of the HC -> optimum saving that x captures, 100 (HC - x) / (HC - optimum):
    100 at the optimum, 0 at HC; nan without a saving to capture (HC <= optimum)."""
    gap = hc - optimum
    return 100.0 * (hc - x) / gap if gap > 0 else float("nan")


def nan_mean(values: list[float]) -> float:
    """Mean of the defined values; nan if there are none."""
    values = [v for v in values if not np.isnan(v)]
    return float(np.mean(values)) if values else float("nan")


def fmt(value: float | None, decimals: int = 1, signed: bool = False) -> str:
    """A number with `decimals` decimals (a sign if `signed`), "–" for nan or None."""
    return "–" if value is None or np.isnan(value) else f"{value:{'+' if signed else ''}.{decimals}f}"


def md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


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


def controller_label(controller: str, house: str, best: dict[str, str]) -> str:
    """The name shown for a controller on a house; "rbc" names that house's best t_RBC."""
    if controller != "rbc":
        return LABELS[controller]
    return f"RBC (t_RBC = {best[house][3:]} h)" if house in best else "RBC (best t_RBC per house)"


def yard_label(controller: str) -> str:
    """The name of a controller in the yardstick and captured-share tables."""
    return "best RBC" if controller == "rbc" else YARDSTICK_LABELS.get(controller) or LABELS[controller]
