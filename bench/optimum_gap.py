"""The optimum's gap to its proven bound per house, with HC's and MPC's bill, MMP and cold draws.

Houses: the shipped house1..house5, or households built here from public profiles (`public-*`):
PV by pvlib on another DWD test reference year region (the TRY files demandlib ships), the
project's load model (ewh_sim.load) scaled to a larger yearly energy, and more hot water
(ewh_sim.dhw, DHWcalc-style). They are built on the fly from seeds, nothing is downloaded.

Usage: .venv/bin/python bench/optimum_gap.py --house house1 public-r12 [--days 365] [--first-day 0]
       [--mpc] [--mpc-forecasts PV:LOAD ...] [--no-optimum] [--cache DIR]
(prints one line per house and controller; asserts nothing)

--mpc-forecasts runs MPC once per PV:LOAD pair of MPCController's forecasts (e.g. perfect:perfect
knows the PV, the load and the draws of its horizon: what foresight is worth over persistence)
"""

import argparse
import math
import sys
from datetime import datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ewh_control.control.rules import HysteresisController  # noqa: E402
from ewh_control.learning.env import EWHVecEnv, run_controllers  # noqa: E402
from ewh_control.planning.mpc import MPCController  # noqa: E402
from ewh_control.planning.optimum import score, solve_cached  # noqa: E402
from ewh_sim.comfort import ComfortBand  # noqa: E402
from ewh_sim.household import HouseholdData  # noqa: E402
from ewh_sim.importer import load_house  # noqa: E402
from ewh_sim.tank import TankParams  # noqa: E402
from tariff_monitor.tariff import TariffParams  # noqa: E402

# name: (TRY region, seed, load kWh/year, PV kWh/year, kWp, tilt, azimuth, hot water L/day)
PUBLIC = {
    "public-r12": (12, 2012, 5200.0, 4500.0, 5.0, 35.0, 180.0, 240.0),   # Mannheim-area weather
    "public-r3": (3, 2003, 6500.0, 3800.0, 4.5, 30.0, 200.0, 300.0),     # Rostock-area weather
}


def public_house(name: str, days: int = 365) -> HouseholdData:
    """A household built from public profiles (see the module docstring), one seeded year from
    1 October 2021 local time, of which the first `days`."""
    from ewh_sim.dhw import draws_l
    from ewh_sim.load import LOCAL_TZ, load_w, local_time, size_for_kwh
    from ewh_sim.pv import pv_power_w

    region, seed, load_kwh, pv_kwh, kwp, tilt, azimuth, draw_l = PUBLIC[name]
    start = datetime(2021, 10, 1, tzinfo=LOCAL_TZ)
    n = 365 * 96
    pv_seq, load_seq, draw_seq = np.random.SeedSequence(seed).spawn(3)
    pv = pv_power_w(start, 365, kwp, tilt, azimuth, 0.14, 1000.0 * kwp, seed=pv_seq, try_region=region)
    pv *= pv_kwh * 3.6e6 / (pv.sum() * 900.0)
    local = local_time(start.timestamp(), n)
    load = load_w(np.random.default_rng(load_seq), local, size_for_kwh(local, load_kwh))
    load *= load_kwh * 3.6e6 / (load.sum() * 900.0)
    draw = np.minimum(draws_l(start, 365, draw_l, seed=draw_seq), TankParams().max_draw_l_per_step)
    house = HouseholdData(name=name, start_s=start.timestamp(), pv_w=pv, load_w=load, draw_l=draw,
                          inverter_w=float(math.ceil(pv.max())))
    return house.window(0, days * 96)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--house", nargs="+", default=[f"house{i}" for i in range(1, 6)])
    p.add_argument("--days", type=int, default=365)
    p.add_argument("--first-day", type=int, default=0)
    p.add_argument("--mpc", action="store_true", help="also run MPC (persistence) through the env")
    p.add_argument("--mpc-forecasts", nargs="+", default=[], metavar="PV:LOAD",
                   help="MPC with these forecasts too (pv_forecast:load_forecast, e.g. perfect:perfect)")
    p.add_argument("--no-optimum", action="store_true",
                   help="only HC (and MPC): the optimum takes minutes of CPU per house-year")
    p.add_argument("--cache", type=Path, help="the optimum's cache (default: none)")
    args = p.parse_args()
    band, tank, tariff = ComfortBand(), TankParams(), TariffParams()
    for name in args.house:
        full = public_house(name) if name in PUBLIC else load_house(name, days=args.first_day + args.days)
        house = full.window(args.first_day * 96, args.days * 96)
        opt = None if args.no_optimum else solve_cached(house, args.cache)
        ctrls = [HysteresisController()] + ([MPCController()] if args.mpc else [])
        pairs = [f.split(":") for f in args.mpc_forecasts]
        ctrls += [MPCController(pv_forecast=pv, load_forecast=load, house=name) for pv, load in pairs]
        labels = ["hc"] + (["mpc"] if args.mpc else []) + [f"mpc {f}" for f in args.mpc_forecasts]
        env = EWHVecEnv([house] * len(ctrls), tank=tank, band=band)
        trace = run_controllers(env, ctrls, env.n_steps)
        rows = {} if opt is None else {"optimum": opt.realised}
        for i, label in enumerate(labels):
            rows[label] = score(house, {k: v[i] for k, v in trace.items()}, band, tariff, tank)
        hc_cold = rows["hc"]["comfort_violations"]
        if opt is None:
            print(f"{name}:", flush=True)
        else:
            d = opt.bound_detail
            print(f"{name}: optimum {opt.realised_eur:.2f} EUR, bound {opt.bound_eur:.2f} EUR (LP {d['lp_eur']:.2f}, "
                  f"Lagrangian {d['lagrangian_eur']:.2f}), gap {100 * opt.gap:.2f} %, cold draws "
                  f"{opt.realised['comfort_violations']} (HC {hc_cold}), {opt.cpu_s:.0f} s CPU", flush=True)
        for label, row in rows.items():
            peaks = ", ".join(f"{m} {kw:.2f}" for m, kw in row["monthly_peaks_kw"])
            print(f"  {label:22s} {row['bill_eur']['total_eur']:8.2f} EUR  MMP {row['mmp_kw']:.3f} kW  cold draws "
                  f"{row['comfort_violations']}  peaks [kW]: {peaks}", flush=True)


if __name__ == "__main__":
    main()
