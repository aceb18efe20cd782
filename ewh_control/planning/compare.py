"""MPC against the paper's baselines on whole house-years, scored as the experiment scores them.

`python -m ewh_control.planning.compare --house house1 ... --out DIR`: HC, RBC (t_RBC 10..13 h)
and MPC with each PV forecast option, every controller in the vectorised env
(EWHVecEnv.run_controllers: two-layer plant, backup H) and metered by grid.run_metrics; one
JSON per (house, controller) and DIR/compare.csv, written atomically.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ewh_control.atomic import write_atomically, write_json_atomically
from ewh_control.control.rules import HysteresisController, RuleBasedController
from ewh_control.planning.mpc import PV_FORECASTS, MPCController
from ewh_control.planning.optimum import score


def controllers(house: str, mpc_forecasts, replan_steps: int, horizon_h: float) -> list[tuple[str, object]]:
    out = [("hc", HysteresisController())]
    out += [(f"rbc{t}", RuleBasedController(t_rbc_h=float(t))) for t in (10, 11, 12, 13)]
    out += [(f"mpc_{f}", MPCController(pv_forecast=f, house=house, replan_steps=replan_steps,
                                       horizon_h=horizon_h)) for f in mpc_forecasts]
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ewh_control.planning.compare", description=__doc__)
    parser.add_argument("--house", nargs="+", required=True)
    parser.add_argument("--days", type=int, default=365)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--forecast", nargs="+", default=list(PV_FORECASTS), choices=PV_FORECASTS)
    parser.add_argument("--replan-steps", type=int, default=1)
    parser.add_argument("--horizon-h", type=float, default=24.0)
    parser.add_argument("--skip-baselines", action="store_true")
    args = parser.parse_args(argv)
    from ewh_control.learning.env import EWHVecEnv, run_controllers
    from ewh_sim.comfort import ComfortBand
    from ewh_sim.importer import load_house
    from ewh_sim.tank import TankParams
    from tariff_monitor.tariff import TariffParams

    lines = ["house,controller,bill_eur,mmp_kw,comfort_violations,ewh_kwh,self_consumption_ratio,wall_s"]
    try:
        for name in args.house:
            house = load_house(name, days=args.days)
            for label, ctrl in controllers(name, args.forecast, args.replan_steps, args.horizon_h):
                if args.skip_baselines and not label.startswith("mpc"):
                    continue
                started = time.perf_counter()
                env = EWHVecEnv([house])
                trace = run_controllers(env, [ctrl], env.n_steps)
                wall = time.perf_counter() - started
                s = score(house, {k: v[0] for k, v in trace.items()}, ComfortBand(), TariffParams(), TankParams())
                s["wall_s"] = wall
                s["mpc_failed_plans"] = getattr(ctrl, "failed_plans", 0)
                write_json_atomically(args.out / name / f"{label}.json", s)
                lines.append(f"{name},{label},{s['bill_eur']['total_eur']:.2f},{s['mmp_kw']:.3f},"
                             f"{s['comfort_violations']},{s['ewh_kwh']:.1f},{s['self_consumption_ratio']:.3f},{wall:.0f}")
                print(lines[-1], flush=True)
                write_atomically(args.out / "compare.csv", "\n".join(lines) + "\n")
    except (ValueError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
