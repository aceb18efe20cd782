"""Issue #24's goal table: the shipped learner against HC, RBC, MPC and the optimum, on the test
houses and on the held-out houses no tuning choice saw.

Per house, for `shipped` (the online test year: stochastic, learning) and `shipped_greedy` (the
pre-trained actor acting greedily, as the agent node runs it): mean bill and MMP with their spread
over runs, cold-draw steps (a draw while the outlet is below T_min) with their range over runs,
litres drawn below the tap's 40 C, and the share of the HC -> optimum saving captured. Goals:
- L1 comfort first: no more cold-draw steps than HC on any house, test and held-out, in both
  modes (mean over runs; a tie is allowed);
- L2 both halves of the title: bill and MMP strictly below the best RBC's and the best MPC's on
  every test house, and >= 92 % of the bill and >= 85 % of the MMP saving captured (mean over the
  test houses);
- L3 generalises: L2's rules on the held-out houses;
- L4 the paper stays reproducible: the paper's actors (`ppo`, `expert_ppo`) keep their rows;
- L5 the grid's CPU time with issue #24's additions (the shipped learner, the yardsticks on the
  held-out houses) is at most 1.5x the grid's without them (grid.grid_cpu: each job's process
  CPU, measured by the run that computed it).
"Best" RBC or MPC is the variant of lowest mean bill on that house (goals.best_variant).
"""

from __future__ import annotations

import pandas as pd

from ewh_control.experiment.common import captured_pct, fmt, md_table, nan_mean
from ewh_control.experiment.goals import FAMILIES, best_variant

MODES = {"shipped": "shipped, online", "shipped_greedy": "shipped, greedy"}
LABELS = {"hc": "HC", "optimum": "optimum", **MODES}
BILL_GOAL_PCT, MMP_GOAL_PCT = 92.0, 85.0
CPU_GOAL_RATIO = 1.5
PARTS = {"paper": "the grid before issue #24", "issue24": "issue #24's additions"}


def _stats(rows: pd.DataFrame) -> dict[str, float]:
    cold = rows.comfort_violations.astype(float)
    return {"n": len(rows), "bill": rows.bill_eur.mean(), "bill_std": rows.bill_eur.std(ddof=1),
            "mmp": rows.mmp_kw.mean(), "mmp_std": rows.mmp_kw.std(ddof=1), "cold": cold.mean(),
            "cold_min": cold.min(), "cold_max": cold.max(),
            "cold_tap_l": pd.to_numeric(rows.get("cold_tap_l"), errors="coerce").mean()}


def house_stats(frame: pd.DataFrame, house: str) -> dict[str, dict[str, float]]:
    """key -> _stats on one house: hc, optimum, rbc and mpc (the best variants, name in
    "variant") and each shipped mode present."""
    rows = frame[frame.house == house]
    picked = {c: c for c in ("hc", "optimum", *MODES) if (rows.controller == c).any()}
    for family, pattern in FAMILIES.items():
        best = best_variant(rows, pattern)
        if house in best:
            picked[family] = best[house]
    return {key: {"variant": c, **_stats(rows[rows.controller == c])} for key, c in picked.items()}


def _rule_misses(per_house: dict, houses: list[str], mode: str) -> tuple[list[str], float, float]:
    """L2's rules for one mode on `houses`: the misses, and the mean captured bill and MMP shares."""
    misses, bill_shares, mmp_shares = [], [], []
    for h in houses:
        r = per_house[h]
        if mode not in r:
            misses.append(f"{h}: no {mode} rows")
            continue
        for metric in ("bill", "mmp"):
            for rival in ("rbc", "mpc"):
                if rival in r and not r[mode][metric] < r[rival][metric]:
                    misses.append(f"{h} {metric} {r[mode][metric]:.3f} vs {r[rival]['variant']} "
                                  f"{r[rival][metric]:.3f}")
        if "hc" in r and "optimum" in r:
            bill_shares.append(captured_pct(r["hc"]["bill"], r[mode]["bill"], r["optimum"]["bill"]))
            mmp_shares.append(captured_pct(r["hc"]["mmp"], r[mode]["mmp"], r["optimum"]["mmp"]))
    return misses, nan_mean(bill_shares), nan_mean(mmp_shares)


def _halves(per_house: dict, houses: list[str], tag: str) -> list[str]:
    out = []
    for mode, label in MODES.items():
        misses, bill, mmp = _rule_misses(per_house, houses, mode)
        shares_ok = bill >= BILL_GOAL_PCT and mmp >= MMP_GOAL_PCT
        out.append(f"{tag} {label}: bill and MMP below the best RBC's and MPC's on every house: "
                   + ("reached" if not misses else "not reached (" + "; ".join(misses) + ")")
                   + f"; captured {fmt(bill)} % of the bill and {fmt(mmp)} % of the MMP saving "
                   f"(goal {BILL_GOAL_PCT:.0f} / {MMP_GOAL_PCT:.0f}): "
                   + ("reached" if shares_ok else "not reached"))
    return out


def goal_status(frame: pd.DataFrame, per_house: dict, houses: list[str], heldout: list[str]) -> list[str]:
    colder = [f"{h} {MODES[m]} {r[m]['cold']:.1f} vs HC {r['hc']['cold']:.0f}"
              for h, r in per_house.items() if "hc" in r for m in MODES if m in r and r[m]["cold"] > r["hc"]["cold"]]
    missing = [f"{h} {MODES[m]}" for h, r in per_house.items() for m in MODES if m not in r]
    out = ["L1 no more cold-draw steps than HC on every house (test and held-out), both modes: "
           + ("reached" if not colder and not missing else
              "not reached (" + "; ".join(colder + [f"no rows: {m}" for m in missing]) + ")")]
    out += _halves(per_house, houses, "L2 test houses,")
    out += (_halves(per_house, heldout, "L3 held-out houses,") if heldout
            else ["L3 held-out houses: none in this grid, not measured"])
    paper = [c for c in ("ppo", "expert_ppo") if not (frame.controller == c).any()]
    out.append("L4 the paper's actors keep their rows: "
               + ("reached" if not paper else "not reached (no rows: " + ", ".join(paper) + ")"))
    return out


def cpu_budget(jobs: list[dict]) -> tuple[str, str]:
    """Markdown table of the grid's CPU seconds per part and kind of job, and goal L5's line."""
    totals: dict[tuple[str, str], list] = {}
    for j in sorted(jobs, key=lambda j: list(PARTS).index(j["part"])):  # stable: the grid's order within a part
        totals.setdefault((j["part"], j["job"]), []).append(j)
    rows = []
    for (part, job), group in totals.items():
        cpu = [j["cpu_s"] for j in group]
        houses = ", ".join(j["house"] for j in group if j.get("house"))
        note = " (resumed: its last invocation)" if any(j.get("resumed") for j in group) else ""
        rows.append([PARTS[part], job + (f" ({houses})" if houses else "") + note,
                     "–" if None in cpu else f"{sum(cpu):.0f}"])
    unmeasured = [j["job"] + (f" {j['house']}" if j.get("house") else "") for j in jobs if j["cpu_s"] is None]
    sums = {p: sum(j["cpu_s"] or 0.0 for j in jobs if j["part"] == p) for p in PARTS}
    for p, label in PARTS.items():
        rows.append([f"**{label}**", "all", f"**{sums[p]:.0f}**"])
    line = (f"L5 the grid's CPU time with issue #24's additions at most {CPU_GOAL_RATIO:g}x without them: ")
    if unmeasured or not sums["paper"]:
        line += "not measured (computed before the grid measured CPU: " + ", ".join(unmeasured) + ")"
    else:
        ratio = (sums["paper"] + sums["issue24"]) / sums["paper"]
        line += (("reached" if ratio <= CPU_GOAL_RATIO else "not reached")
                 + f" ({ratio:.2f}x: {sums['paper'] + sums['issue24']:.0f} s against {sums['paper']:.0f} s)")
    return md_table(["part", "jobs", "process CPU [s]"], rows), line


def learner_section(frame: pd.DataFrame, houses: list[str], heldout: list[str],
                    cpu_jobs: list[dict] | None = None) -> str:
    """Markdown: the per-house table of the shipped learner and the status of goals L1-L5 (L5
    needs the grid's `cpu_jobs`, grid.grid_cpu)."""
    frame = frame[frame.controller != "optimum_bound"]
    per_house = {h: house_stats(frame, h) for h in houses + heldout}
    table = []
    for h, rows in per_house.items():
        hc, opt = rows.get("hc"), rows.get("optimum")
        for key, r in rows.items():
            label = f"{key.upper()} ({r['variant']})" if key in FAMILIES else LABELS[key]
            shares = [captured_pct(hc[m], r[m], opt[m]) if hc and opt else float("nan") for m in ("bill", "mmp")]
            table.append([h + (" (held-out)" if h in heldout else ""), label, str(r["n"]),
                          f"{r['bill']:.2f} ({fmt(r['bill_std'], 2)})", f"{r['mmp']:.3f} ({fmt(r['mmp_std'], 3)})",
                          f"{r['cold']:.1f} ({r['cold_min']:.0f}..{r['cold_max']:.0f})", fmt(r["cold_tap_l"], 0),
                          fmt(shares[0]), fmt(shares[1])])
    header = ["house", "controller", "runs", "bill [EUR] (std)", "MMP [kW] (std)",
              "cold-draw steps (range over runs)", "L drawn below 40 C", "bill saving captured [%]",
              "MMP saving captured [%]"]
    goals = goal_status(frame, per_house, houses, heldout)
    cpu = []
    if cpu_jobs:
        cpu_table, cpu_line = cpu_budget(cpu_jobs)
        goals.append(cpu_line)
        cpu = ["The grid's CPU time (each job's process CPU, as measured by the run that computed "
               "it; a cached result keeps its figure):", cpu_table]
    return "\n\n".join([
        "## Issue #24 goals: the shipped learner",
        "The project's learner (`SHIPPED_LEVERS` in ewh_control.learning.config, what the agent node "
        "runs by default): online, the test year with the stochastic policy learning; greedy, the "
        "pre-trained actor as the agent node runs it. Held-out houses were never used for a tuning "
        "choice.",
        md_table(header, table),
        "\n".join(f"- {s}" for s in goals), *cpu])
