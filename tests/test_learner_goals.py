"""Issue #24's goal table (experiment.learner_goals): every rule at its edges, hand-computed: a tie
on cold draws, a bill equal to a rival's, a share at its threshold, and the CPU budget (L5)."""

import pandas as pd

from ewh_control.experiment.learner_goals import cpu_budget, learner_section


def _rows(house, controller, bills, mmps, cold):
    return [{"house": house, "controller": controller, "run": r, "bill_eur": b, "mmp_kw": m,
             "comfort_violations": cold, "cold_tap_l": 0.0} for r, (b, m) in enumerate(zip(bills, mmps))]


def _frame(shipped_bill=910.0, shipped_mmp=4.125, greedy_cold=4):
    """HC 1000 EUR / 5 kW / 4 cold draws, optimum 900 / 4.0, best RBC 950 / 4.6, MPC 940 / 4.4."""
    rows = []
    for house in ("h1", "x1"):
        rows += _rows(house, "hc", [1000.0], [5.0], 4) + _rows(house, "optimum", [900.0], [4.0], 0)
        rows += _rows(house, "rbc10", [960.0], [4.5], 4) + _rows(house, "rbc11", [950.0], [4.6], 4)
        rows += _rows(house, "mpc_persistence", [940.0], [4.4], 1)
        rows += _rows(house, "shipped", [shipped_bill - 1, shipped_bill + 1], [shipped_mmp] * 2, 3)
        rows += _rows(house, "shipped_greedy", [shipped_bill] * 2, [shipped_mmp] * 2, greedy_cold)
    rows += _rows("h1", "ppo", [950.0], [4.5], 4) + _rows("h1", "expert_ppo", [940.0], [4.5], 4)
    return pd.DataFrame(rows)


def _goals(frame, cpu_jobs=None):
    text = learner_section(frame, ["h1"], ["x1"], cpu_jobs)
    lines = [line for line in text.splitlines() if line.startswith("- L")]
    return {f"L{i}": "\n".join(x for x in lines if x.startswith(f"- L{i} ")) for i in range(1, 6)}


def test_l1_allows_as_many_cold_draws_as_hc_and_not_one_more():
    assert _goals(_frame(greedy_cold=4))["L1"].endswith(": reached")
    missed = _goals(_frame(greedy_cold=5))["L1"]
    assert "not reached (h1 shipped, greedy 5.0 vs HC 4" in missed and "x1 shipped, greedy 5.0" in missed


def test_l2_needs_bill_and_mmp_strictly_below_the_best_rival_and_the_shares_at_their_goals():
    # 910 EUR: 90 % of the 100 EUR saving; 4.125 kW: 87.5 % of the 1 kW saving
    line = _goals(_frame())["L2"]
    assert ("L2 test houses, shipped, online: bill and MMP below the best RBC's and MPC's on every house: "
            "reached") in line
    assert "captured 90.0 % of the bill and 87.5 % of the MMP saving (goal 92 / 85): not reached" in line
    reached = _goals(_frame(shipped_bill=908.0))["L2"]   # 92.0 %: at the goal reaches it
    assert "captured 92.0 % of the bill and 87.5 % of the MMP saving (goal 92 / 85): reached" in reached
    tie = _goals(_frame(shipped_mmp=4.4))["L2"]          # equal to MPC's MMP is not below it
    assert "not reached (h1 mmp 4.400 vs mpc_persistence 4.400)" in tie
    assert _goals(_frame())["L3"].startswith("- L3 held-out houses, shipped, online: bill and MMP below")


def _jobs(paper_s=100.0, extra_s=50.0, resumed=False):
    return [{"job": "baselines (HC, RBC; every house)", "part": "paper", "cpu_s": 10.0},
            {"job": "training shipped", "part": "issue24", "cpu_s": extra_s - 5.0, "resumed": resumed},
            {"job": "training ppo", "part": "paper", "cpu_s": paper_s - 40.0, "resumed": False},
            {"job": "optimum", "house": "h1", "part": "paper", "cpu_s": 30.0},
            {"job": "optimum", "house": "x1", "part": "issue24", "cpu_s": 5.0}]


def test_l5_is_the_cpu_of_both_parts_over_the_paper_grid_and_reaches_at_1_5x():
    table, line = cpu_budget(_jobs(100.0, 50.0))
    assert line.endswith("reached (1.50x: 150 s against 100 s)")
    assert "| the grid before issue #24 | optimum (h1) | 30 |" in table
    assert "| **issue #24's additions** | all | **50** |" in table
    parts = [row.split(" | ")[0] for row in table.splitlines()[2:6]]   # the paper's part first
    assert parts == ["| the grid before issue #24"] * 3 + ["| issue #24's additions"]
    assert cpu_budget(_jobs(100.0, 51.0))[1].endswith("not reached (1.51x: 151 s against 100 s)")
    assert "training shipped (resumed: its last invocation) | 45 |" in cpu_budget(_jobs(resumed=True))[0]


def test_l5_is_not_measured_while_a_job_has_no_cpu_figure():
    jobs = _jobs()
    jobs[3]["cpu_s"] = None   # optimum h1
    table, line = cpu_budget(jobs)
    assert "not measured (computed before the grid measured CPU: optimum h1)" in line
    assert "| the grid before issue #24 | optimum (h1) | – |" in table
    assert _goals(_frame(), jobs)["L5"] and not _goals(_frame())["L5"]
