"""Issue #15's goal table: captured shares, best variants, spreads and goal status from rows; every
rule at its edges (ties, thresholds, each condition of an `and` false alone), hand-computed."""

import numpy as np
import pandas as pd
import pytest

from ewh_control.experiment.common import captured_pct
from ewh_control.experiment.goals import BILL_GOAL_PCT, MMP_GOAL_PCT, best_variant, goal_section, house_rows


def _rows(house, controller, bills, mmps, comfort):
    return [{"house": house, "controller": controller, "run": r, "bill_eur": b, "mmp_kw": m,
             "comfort_violations": comfort} for r, (b, m) in enumerate(zip(bills, mmps))]


def _frame(expert_bills=(900.0, 902.0), expert_comfort=3):
    rows = []
    for house in ("h1", "h2"):
        rows += _rows(house, "hc", [1000.0], [5.0], 4)
        rows += _rows(house, "optimum", [900.0], [4.0], 0)
        rows += _rows(house, "optimum_bound", [899.0], [float("nan")], 0)
        rows += _rows(house, "rbc10", [960.0], [4.6], 4) + _rows(house, "rbc11", [950.0], [4.8], 4)
        rows += _rows(house, "mpc_perfect", [930.0], [4.3], 1) + _rows(house, "mpc_persistence", [940.0], [4.4], 1)
        rows += _rows(house, "ppo", [910.0, 930.0], [4.2, 4.4], 2)
        rows += _rows(house, "expert_ppo", list(expert_bills), [4.1, 4.1], expert_comfort)
    return pd.DataFrame(rows)


def test_captured_share_and_best_variants():
    assert captured_pct(1000.0, 920.0, 900.0) == pytest.approx(80.0)
    assert np.isnan(captured_pct(900.0, 900.0, 900.0))
    frame = _frame()
    assert best_variant(frame, r"rbc\d+") == {"h1": "rbc11", "h2": "rbc11"}
    rows = house_rows(frame, "h1")
    assert rows["mpc"]["variant"] == "mpc_perfect" and rows["rbc"]["bill"] == 950.0
    assert rows["ppo"]["bill"] == 920.0 and rows["ppo"]["bill_std"] == pytest.approx(np.std([910, 930], ddof=1))


def test_goals_reached_and_missed_are_named_with_their_margins():
    text = goal_section(_frame(), ["h1", "h2"])
    # expert: bill 901 -> 99 % of the 100 EUR saving, MMP 4.1 -> 90 % of the 1 kW saving
    assert "| h1 | expert PPO | 2 | 901.00 (1.41) | 4.100 (0.000) | 99.0 | 90.0 | 3.0 (4.0) |" in text
    assert "G1 expert PPO below PPO, best RBC and best MPC on every house: reached" in text
    assert "G2 expert PPO's bill spread below PPO's on every house: reached" in text
    assert "G3 better learner (expert PPO) captures >= 90 % of the bill and >= 80 % of the MMP saving: reached" in text
    assert "G4 no more comfort violations than HC: reached" in text
    missed = goal_section(_frame(expert_bills=(915.0, 945.0), expert_comfort=5), ["h1", "h2"])
    assert "G1 expert PPO below PPO, best RBC and best MPC on every house: not reached (h1 bill +1.1 % vs ppo" in missed
    assert "G2 expert PPO's bill spread below PPO's on every house: not reached (h1 21.21 vs 14.14 EUR" in missed
    assert ("G3 better learner (PPO) captures >= 90 % of the bill and >= 80 % of the MMP saving: "
            "not reached (80.0 % and 70.0 %)") in missed
    assert ("G4 no more comfort violations than HC: "
            "not reached (h1 expert PPO comfort_violations 5.0 vs HC 4.0") in missed


def test_without_optimum_rows_the_shares_are_not_measured():
    frame = _frame()
    text = goal_section(frame[frame.controller != "optimum"], ["h1"])
    assert "G3 captured shares: no optimum rows, not measured" in text


# --- Each rule at its edges ---------------------------------------------------------------------
# One house unless said; HC 1000 EUR / 10 kW, optimum 900 EUR / 5 kW: a share of 1 % is 1 EUR of
# bill or 0.05 kW of MMP. All values are exact in binary, so a tie is a tie.

BASE = {"hc": ([1000.0], [10.0], 4), "optimum": ([900.0], [5.0], 0),
        "rbc12": ([960.0], [7.0], 4), "mpc_persistence": ([950.0], [6.5], 4),
        "ppo": ([940.0, 944.0], [6.25, 6.25], 4), "expert_ppo": ([920.0, 922.0], [6.0, 6.0], 4)}


def _table(houses=("h1",), extra=None, **controllers):
    """goal_section of BASE with `controllers` replaced (name=(bills, mmps, comfort)) on every
    house, `extra` {house: {name: ...}} on one house only."""
    rows = []
    for house in houses:
        spec = {**BASE, **controllers, **(extra or {}).get(house, {})}
        for name, (bills, mmps, comfort) in spec.items():
            rows += _rows(house, name, bills, mmps, comfort)
    return goal_section(pd.DataFrame(rows), list(houses))


def _status(text: str, goal: str) -> str:
    return next(line for line in text.splitlines() if line.startswith(f"- {goal} "))


def test_captured_share_is_a_percentage_of_the_hc_to_optimum_saving():
    assert captured_pct(1000.0, 900.0, 900.0) == 100.0    # the optimum captures it all
    assert captured_pct(1000.0, 1000.0, 900.0) == 0.0     # HC captures nothing
    assert captured_pct(1000.0, 910.0, 900.0) == 90.0     # percent, not the fraction 0.9
    assert captured_pct(1000.0, 880.0, 900.0) == 120.0    # below the optimum (an MMP can be)
    assert captured_pct(1000.0, 1100.0, 900.0) == -100.0  # worse than HC
    assert np.isnan(captured_pct(900.0, 950.0, 900.0))    # no saving to capture: undefined
    assert np.isnan(captured_pct(900.0, 950.0, 1000.0))   # the optimum above HC: undefined


def test_the_table_shows_shares_in_percent_of_the_means_over_runs():
    text = _table()
    # expert: mean bill 921 -> 100 (1000 - 921) / 100 = 79 %; MMP 6 -> 100 (10 - 6) / 5 = 80 %
    assert "| h1 | expert PPO | 2 | 921.00 (1.41) | 6.000 (0.000) | 79.0 | 80.0 | 4.0 (4.0) |" in text
    assert "| h1 | RBC (rbc12) | 1 | 960.00 (–) | 7.000 (–) | 40.0 | 60.0 | 4.0 (4.0) |" in text
    assert "| expert PPO | 79.0 | 80.0 |" in text  # the mean over houses


def test_the_shares_mean_over_houses_leaves_out_a_house_without_a_saving():
    text = _table(houses=("h1", "h2"), extra={"h2": {"optimum": ([1000.0], [10.0], 0)}})
    assert "| h2 | expert PPO | 2 | 921.00 (1.41) | 6.000 (0.000) | – | – | 4.0 (4.0) |" in text
    assert "| expert PPO | 79.0 | 80.0 |" in text  # h1's alone, not nan, not (79 + 0) / 2


def test_best_variant_is_the_lowest_mean_bill_and_the_first_by_name_on_a_tie():
    rows = _rows("h1", "rbc10", [950.0, 970.0], [1, 1], 0) + _rows("h1", "rbc11", [955.0], [1], 0)
    rows += _rows("h2", "rbc12", [940.0], [1], 0) + _rows("h2", "rbc11", [940.0], [1], 0)
    assert best_variant(pd.DataFrame(rows), r"rbc\d+") == {"h1": "rbc11", "h2": "rbc11"}


def test_g1_needs_expert_ppo_strictly_below_its_best_rival_on_bill_and_mmp():
    assert _status(_table(), "G1").endswith(": reached")
    # the rival is the lowest (here the best MPC, 930), not the first (PPO, 942)
    mpc_lower = _table(mpc_persistence=([930.0], [6.5], 4), expert_ppo=([931.0, 931.0], [6.0, 6.0], 4))
    assert _status(mpc_lower, "G1").endswith("not reached (h1 bill +0.1 % vs mpc)")
    # a tie on the bill with the best rival (PPO, mean 942) is not below it
    tie_bill = _table(expert_ppo=([942.0, 942.0], [6.0, 6.0], 4))
    assert _status(tie_bill, "G1").endswith("not reached (h1 bill +0.0 % vs ppo)")
    just_below = _table(expert_ppo=([941.5, 941.5], [6.0, 6.0], 4))
    assert _status(just_below, "G1").endswith(": reached")
    # the bill below every rival but the MMP tied with PPO's: missed on the MMP alone
    tie_mmp = _table(expert_ppo=([920.0, 922.0], [6.25, 6.25], 4))
    assert _status(tie_mmp, "G1").endswith("not reached (h1 mmp +0.0 % vs ppo)")
    # every house: one house missing it is enough
    one_house = _table(houses=("h1", "h2"), extra={"h2": {"expert_ppo": ([960.0, 960.0], [6.0, 6.0], 4)}})
    assert _status(one_house, "G1").endswith("not reached (h2 bill +1.9 % vs ppo)")


def test_g2_needs_expert_ppo_spread_strictly_below_ppo_on_every_house():
    assert _status(_table(), "G2").endswith(": reached")  # std 1.41 vs 2.83 EUR
    tie = _table(expert_ppo=([920.0, 924.0], [6.0, 6.0], 4))  # both std 2.83
    assert _status(tie, "G2").endswith("not reached (h1 2.83 vs 2.83 EUR)")
    one_house = _table(houses=("h1", "h2"), extra={"h2": {"expert_ppo": ([918.0, 926.0], [6.0, 6.0], 4)}})
    assert _status(one_house, "G2").endswith("not reached (h2 5.66 vs 2.83 EUR)")


def test_g3_needs_both_thresholds_reached_and_a_share_at_a_threshold_reaches_it():
    assert (BILL_GOAL_PCT, MMP_GOAL_PCT) == (90.0, 80.0)
    at = _table(expert_ppo=([905.0, 915.0], [6.0, 6.0], 4))  # exactly 90.0 % and 80.0 %
    assert _status(at, "G3") == ("- G3 better learner (expert PPO) captures >= 90 % of the bill and "
                                 ">= 80 % of the MMP saving: reached (90.0 % and 80.0 %)")
    mmp_below = _table(expert_ppo=([905.0, 915.0], [6.0, 6.0625], 4))  # MMP 79.4 %
    assert _status(mmp_below, "G3").endswith("not reached (90.0 % and 79.4 %)")
    bill_below = _table(expert_ppo=([905.5, 915.0], [6.0, 6.0], 4))  # bill 89.75 %
    assert _status(bill_below, "G3").endswith("not reached (89.8 % and 80.0 %)")
    # the threshold is on the mean over houses: 95 and 84 % average to 89.5 %
    mean = _table(houses=("h1", "h2"), expert_ppo=([905.0, 905.0], [6.0, 6.0], 4),
                  extra={"h2": {"expert_ppo": ([916.0, 916.0], [6.0, 6.0], 4)}})
    assert _status(mean, "G3").endswith("not reached (89.5 % and 80.0 %)")


def test_g3_judges_the_learner_of_higher_bill_share_and_expert_ppo_on_a_tie():
    # PPO captures more of the bill (95 %) but 70 % of the MMP: it is the better learner, and misses
    ppo_better = _table(ppo=([905.0, 905.0], [8.5, 8.5], 4), expert_ppo=([909.0, 909.0], [5.5, 5.5], 4))
    assert _status(ppo_better, "G3").startswith("- G3 better learner (PPO)")
    assert _status(ppo_better, "G3").endswith("not reached (95.0 % and 30.0 %)")
    tie = _table(ppo=([910.0, 910.0], [9.0, 9.0], 4), expert_ppo=([910.0, 910.0], [6.0, 6.0], 4))
    assert _status(tie, "G3").endswith("(expert PPO) captures >= 90 % of the bill and >= 80 % of the MMP "
                                       "saving: reached (90.0 % and 80.0 %)")


def test_g4_allows_as_many_comfort_violations_as_hc_not_one_more_for_either_learner():
    assert _status(_table(), "G4").endswith(": reached")  # 4 = 4 everywhere
    ppo_more = _table(ppo=([940.0, 944.0], [6.25, 6.25], 5))
    assert _status(ppo_more, "G4").endswith("not reached (h1 PPO comfort_violations 5.0 vs HC 4.0)")
    one_house = _table(houses=("h1", "h2"), extra={"h2": {"expert_ppo": ([920.0, 922.0], [6.0, 6.0], 5)}})
    assert _status(one_house, "G4").endswith("not reached (h2 expert PPO comfort_violations 5.0 vs HC 4.0)")


def test_g4_holds_for_every_comfort_column():
    rows = []
    for name, (bills, mmps, comfort) in BASE.items():
        rows += [{**r, "comfort_cold_l": 10.0 + (name == "expert_ppo")}
                 for r in _rows("h1", name, bills, mmps, comfort)]
    text = goal_section(pd.DataFrame(rows), ["h1"])
    assert _status(text, "G4").endswith("not reached (h1 expert PPO comfort_cold_l 11.0 vs HC 10.0)")
