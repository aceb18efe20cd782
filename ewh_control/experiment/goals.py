"""Issue #15's goal table: the learners against RBC, MPC and the perfect-foresight optimum.

From runs.csv's rows (one per house, controller and run): per house each learner's mean bill and
MMP with their spread over runs, its share of the HC -> optimum saving captured,
100 (HC - X) / (HC - optimum) on the means, the best RBC and MPC beside it, comfort against HC;
then where each goal stands, with the margin when it is missed:
- G1: expert PPO's mean bill and MMP below PPO's, the best RBC's and the best MPC's on every house;
- G2: expert PPO's run-to-run bill spread (std over runs) below PPO's on every house;
- G3: the better learner (of the higher bill share; expert PPO on a tie) captures >= 90 % of
  the bill saving and >= 80 % of the MMP saving, on average over the houses (a house where the
  optimum saves nothing has no share and is left out);
- G4: no learner has more comfort violations than HC on any house, for every comfort_* column.
"Best" RBC or MPC is the variant (rbc10.., mpc_<forecast>) of lowest mean bill on that house.
"Below" is strict: a tie misses G1 and G2; a share at a G3 threshold reaches it; G4 allows a tie.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ewh_control.experiment.common import LABELS, captured_pct, fmt, md_table, nan_mean

LEARNERS = ("expert_ppo", "ppo")  # the online test year (stochastic, learning), as the paper
GREEDY_LEARNERS = ("expert_ppo_greedy", "ppo_greedy")  # shown when present
FAMILIES = {"rbc": r"rbc\d+", "mpc": r"mpc_\w+"}  # best variant per house by mean bill
BILL_GOAL_PCT, MMP_GOAL_PCT = 90.0, 80.0


def best_variant(frame: pd.DataFrame, pattern: str) -> dict[str, str]:
    """house -> the controller matching `pattern` of lowest mean bill there (on a tie, the
    first by name)."""
    rows = frame[frame.controller.str.fullmatch(pattern)]
    bills = rows.groupby(["house", "controller"])["bill_eur"].mean().reset_index()
    best = bills.loc[bills.groupby("house")["bill_eur"].idxmin()]
    return dict(zip(best.house, best.controller))


def comfort_columns(frame: pd.DataFrame) -> list[str]:
    return [c for c in frame.columns if c.startswith("comfort_")]


def house_rows(frame: pd.DataFrame, house: str) -> dict[str, dict[str, float]]:
    """controller -> mean and std over runs of bill and MMP, comfort means, on one house; the
    best RBC and MPC appear under "rbc" and "mpc" with their variant's name in "variant"."""
    rows = frame[frame.house == house]
    names = [c for c in ("hc", "optimum", *LEARNERS, *GREEDY_LEARNERS) if (rows.controller == c).any()]
    picked = {c: c for c in names}
    for family, pattern in FAMILIES.items():
        best = best_variant(rows, pattern)
        if house in best:
            picked[family] = best[house]
    out = {}
    for key, controller in picked.items():
        g = rows[rows.controller == controller]
        out[key] = {"variant": controller, "n": len(g),
                    "bill": g.bill_eur.mean(), "bill_std": g.bill_eur.std(ddof=1),
                    "mmp": g.mmp_kw.mean(), "mmp_std": g.mmp_kw.std(ddof=1),
                    **{c: g[c].mean() for c in comfort_columns(frame)}}
    return out


TRIED = ("What was tried towards these goals, with ablations over seeds (kept and not kept): "
         "[learning.md](../learning.md#expert-actor-ablations-issue-15) and "
         "[its shared output layer]"
         "(../learning.md#shared-output-layer-in-pre-training-issue-15-departure-from-the-paper).")


def goal_section(frame: pd.DataFrame, houses: list[str]) -> str:
    """Markdown: the per-house goal table and the status of goals G1-G4 (module docstring)."""
    frame = frame[frame.controller != "optimum_bound"]
    per_house = {h: house_rows(frame, h) for h in houses}
    comfort = comfort_columns(frame)
    header = (["house", "controller", "runs", "bill [EUR] (std)", "MMP [kW] (std)",
               "bill saving captured [%]", "MMP saving captured [%]"]
              + [f"{c} (HC)" for c in comfort])
    table = []
    shares: dict[str, dict[str, list[float]]] = {}
    for house, rows in per_house.items():
        hc, opt = rows.get("hc"), rows.get("optimum")
        for key, r in rows.items():
            if key == "hc":
                continue
            label = f"{key.upper()} ({r['variant']})" if key in FAMILIES else LABELS[key]
            bill_share = captured_pct(hc["bill"], r["bill"], opt["bill"]) if hc and opt else float("nan")
            mmp_share = captured_pct(hc["mmp"], r["mmp"], opt["mmp"]) if hc and opt else float("nan")
            shares.setdefault(key, {"bill": [], "mmp": []})
            shares[key]["bill"].append(bill_share)
            shares[key]["mmp"].append(mmp_share)
            cells = [house, label, str(r["n"]), f"{r['bill']:.2f} ({fmt(r['bill_std'], 2)})",
                     f"{r['mmp']:.3f} ({fmt(r['mmp_std'], 3)})", fmt(bill_share), fmt(mmp_share)]
            cells += [f"{fmt(r[c])} ({fmt(hc[c]) if hc else '–'})" for c in comfort]
            table.append(cells)
    means = md_table(["controller", "bill saving captured, mean over houses [%]", "MMP saving captured [%]"],
                     [[LABELS.get(key, key.upper()), fmt(nan_mean(s["bill"])), fmt(nan_mean(s["mmp"]))]
                      for key, s in shares.items()])
    return "\n\n".join(["## Issue #15 goals", md_table(header, table), means,
                        "\n".join(f"- {s}" for s in goal_status(per_house, shares, comfort)),
                        TRIED])


def goal_status(per_house: dict, shares: dict, comfort: list[str]) -> list[str]:
    """One line per goal: reached, or not reached with the margin and the houses that miss it."""
    out = []
    misses = []
    for house, rows in per_house.items():
        if "expert_ppo" not in rows:
            continue
        for metric in ("bill", "mmp"):
            rivals = {k: rows[k][metric] for k in ("ppo", "rbc", "mpc") if k in rows}
            if rivals:
                best = min(rivals, key=rivals.get)
                margin = 100 * (rows["expert_ppo"][metric] - rivals[best]) / rivals[best]
                if margin >= 0:
                    misses.append(f"{house} {metric} {margin:+.1f} % vs {best}")
    out.append("G1 expert PPO below PPO, best RBC and best MPC on every house: "
               + ("reached" if not misses else "not reached (" + "; ".join(misses) + ")"))
    wider = [f"{h} {r['expert_ppo']['bill_std']:.2f} vs {r['ppo']['bill_std']:.2f} EUR"
             for h, r in per_house.items() if "expert_ppo" in r and "ppo" in r
             and not r["expert_ppo"]["bill_std"] < r["ppo"]["bill_std"]]
    out.append("G2 expert PPO's bill spread below PPO's on every house: "
               + ("reached" if not wider else "not reached (" + "; ".join(wider) + ")"))
    learners = {k: nan_mean(shares[k]["bill"]) for k in LEARNERS if k in shares}
    defined = {k: v for k, v in learners.items() if not np.isnan(v)}
    if defined:
        better = max(defined, key=defined.get)
        bill, mmp = defined[better], nan_mean(shares[better]["mmp"])
        reached = bill >= BILL_GOAL_PCT and mmp >= MMP_GOAL_PCT
        out.append(f"G3 better learner ({LABELS[better]}) captures >= {BILL_GOAL_PCT:.0f} % of the bill "
                   f"and >= {MMP_GOAL_PCT:.0f} % of the MMP saving: "
                   + ("reached" if reached else "not reached")
                   + f" ({bill:.1f} % and {fmt(mmp)} %)")
    else:
        out.append("G3 captured shares: no optimum rows, not measured")
    worse = [f"{h} {LABELS[k]} {c} {r[k][c]:.1f} vs HC {r['hc'][c]:.1f}"
             for h, r in per_house.items() if "hc" in r for k in LEARNERS if k in r
             for c in comfort if r[k][c] > r["hc"][c]]
    out.append("G4 no more comfort violations than HC: "
               + ("reached" if not worse else "not reached (" + "; ".join(worse) + ")"))
    return out
