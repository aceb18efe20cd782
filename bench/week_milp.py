"""Where the true optimum of a week lies: the optimum's schedule against one MILP over the whole week.

For each house and sampled week (a 7-day run from `--first-day`, tank at 50 C as every run starts)
it prints, all in EUR with the fixed tax:
- realised: the optimum's schedule (solve_house: 4-h relax-and-fix blocks) through the plant;
- week MILP: the run's programme (comfort at T_min, no margin: the bound's programme) as ONE
  MILP in HiGHS within `--time-limit` s: its best schedule's model cost, that schedule realised
  through the plant, and HiGHS's proven dual bound;
- the proven bounds the optimum reports: the Lagrangian day bound and the LP.
The true optimum of the bound's programme lies between the MILP's dual bound and its best cost:
when even that range is wider than 1 % of the realised bill, 1 % cannot be proven this way.

Usage: .venv/bin/python bench/week_milp.py --house house1 public-r12 --first-day 0 63 [--time-limit 60]
(asserts nothing; one line per house and week)
"""

import argparse
import sys
import time
from pathlib import Path

import highspy
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from optimum_gap import PUBLIC, public_house  # noqa: E402

from ewh_control.planning.highs import highs_lp  # noqa: E402
from ewh_control.planning.house_bound import fixed_tax_eur  # noqa: E402
from ewh_control.planning.model import TankModel  # noqa: E402
from ewh_control.planning.optimum import realise, solve_house  # noqa: E402
from ewh_control.planning.problem import programme, run_window  # noqa: E402
from ewh_sim.comfort import ComfortBand  # noqa: E402
from ewh_sim.importer import load_house  # noqa: E402
from ewh_sim.tank import TankParams  # noqa: E402
from tariff_monitor.tariff import TariffParams  # noqa: E402


def week_milp(house, tank: TankParams, band: ComfortBand, tariff: TariffParams, time_limit_s: float, start_u=None):
    """(best model cost, proven dual bound, schedule u, HiGHS status) of the run as one MILP;
    `start_u` (the optimum's applied commands) is offered to HiGHS as its first incumbent (the
    rest of the columns completed by HiGHS), used where the model finds it feasible."""
    model = TankModel.from_params(tank)
    n = len(house)
    stamps = house.start_s + house.step_s * np.arange(n)
    window = run_window(stamps, house.pv_w, house.load_w, model.draw_energy_j(house.draw_l), tariff, house.step_s)
    prog = programme(model, window, 50.0, 0.0, band, tariff, margin_c=0.0)
    fixed = fixed_tax_eur(stamps, tariff, house.step_s)
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    h.setOptionValue("time_limit", float(time_limit_s))
    h.setOptionValue("mip_rel_gap", 1e-6)
    integrality = np.r_[np.ones(n, dtype=bool), np.zeros(prog.cost.size - n, dtype=bool)]
    h.passModel(highs_lp(prog.cost, prog.a, prog.row_lo, prog.row_hi, prog.col_lo, prog.col_hi, integrality))
    if start_u is not None:
        h.setSolution(n, np.arange(n, dtype=np.int32), np.asarray(start_u, dtype=float))
    h.run()
    info = h.getInfo()
    u = (np.asarray(h.getSolution().col_value)[:n] >= 0.5).astype(np.int8)
    return (float(info.objective_function_value) + prog.constant + fixed,
            float(info.mip_dual_bound) + prog.constant + fixed, u, h.modelStatusToString(h.getModelStatus()))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--house", nargs="+", default=[f"house{i}" for i in range(1, 6)])
    p.add_argument("--first-day", type=int, nargs="+", default=[0])
    p.add_argument("--days", type=int, default=7)
    p.add_argument("--time-limit", type=float, default=60.0, help="HiGHS seconds for each week MILP")
    args = p.parse_args()
    band, tank, tariff = ComfortBand(), TankParams(), TariffParams()
    print("house first-day | realised | week MILP: model cost / realised / proven bound (status, s) | "
          "Lagrangian | LP | gaps to realised: MILP bound, Lagrangian", flush=True)
    for name in args.house:
        for first in args.first_day:
            full = public_house(name) if name in PUBLIC else load_house(name, days=first + args.days)
            house = full.window(first * 96, args.days * 96)
            opt = solve_house(house, tank, band, tariff)
            started = time.perf_counter()
            cost, dual, u, status = week_milp(house, tank, band, tariff, args.time_limit, opt.trace["u"])
            wall = time.perf_counter() - started
            milp_real, _ = realise(house, u, tank, band, tariff)
            d, real = opt.bound_detail, opt.realised_eur
            print(f"{name} {first:3d} | {real:.2f} | {cost:.2f} / {milp_real['bill_eur']['total_eur']:.2f} / "
                  f"{dual:.2f} ({status}, {wall:.0f} s) | {d['lagrangian_eur']:.2f} | {d['lp_eur']:.2f} | "
                  f"{100 * (real - dual) / real:.2f} %, {100 * (real - opt.bound_eur) / real:.2f} % | cold draws "
                  f"optimum {opt.realised['comfort_violations']}, MILP {milp_real['comfort_violations']}",
                  flush=True)


if __name__ == "__main__":
    main()
