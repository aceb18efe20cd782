"""The fleet study's speed: house-years per second and per CPU-second for fleets of 10^3, 10^4
(10^5) houses on the local executor and on Ray, in one run, and Ray's overhead against local.

A house-year is one house's year under all three controllers (HC, RBC 13 h, the shipped actor),
its generation included. CPU-seconds are the chunks' own process CPU time (summed over workers);
wall-clock includes the executor's start (worker processes, or a local Ray instance) and end.
Then one chunk of 250 houses in-process, split into generation and each controller's year.

Usage: .venv/bin/python bench/fleet_speed.py [--houses 1000 10000] [--days 365] [--chunk 250]
(prints a markdown table; asserts nothing)
"""

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ewh_control.experiment import fleet_houses as fh  # noqa: E402
from ewh_control.experiment import fleet_sim
from ewh_control.experiment.fleet import run_fleet  # noqa: E402


def split(days: int, n: int = 250) -> str:
    """CPU ms per house: generation (with its inputs' preparation) and each controller's year."""
    fleet_sim.run_chunk(0, 0, 2, days)  # compiled kernels, calendars and PV library in place
    t0 = time.process_time()
    specs = [fh.sample_house(0, i) for i in range(n)]
    inputs = fleet_sim.prepare(lambda r: fh.build_house(0, specs[r], days), specs, days)
    parts = [f"generation {1e3 * (time.process_time() - t0) / n:.1f}"]
    for c in fleet_sim.CONTROLLERS:
        t0 = time.process_time()
        fleet_sim.simulate(inputs, c)
        parts.append(f"{c} {1e3 * (time.process_time() - t0) / n:.1f}")
    return ", ".join(parts) + f" ms CPU per house ({days} days, {n} houses in-process)"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--houses", type=int, nargs="+", default=[1000, 10000])
    p.add_argument("--days", type=int, default=365)
    p.add_argument("--chunk", type=int, default=250)
    args = p.parse_args()
    print(f"machine: {os.cpu_count()} CPUs, load average before {os.getloadavg()[0]:.1f}; "
          f"{args.days} days, chunks of {args.chunk}")
    print(split(args.days))
    print("| houses | executor | wall [s] | CPU [s] | house-years/s | house-years/CPU-s | Ray overhead (wall) "
          "| load avg |")
    print("|---|---|---|---|---|---|---|---|")
    for n in args.houses:
        walls = {}
        for ex in ("local", "ray"):
            run = run_fleet(0, n, args.days, args.chunk, ex, progress=False)
            walls[ex] = run["wall_s"]
            years = n * args.days / 365.0
            overhead = f"{100 * (walls['ray'] / walls['local'] - 1):+.1f} %" if ex == "ray" else ""
            print(f"| {n:,} | {ex} | {run['wall_s']:.1f} | {run['cpu_s']:.1f} | {years / run['wall_s']:.2f} | "
                  f"{years / run['cpu_s']:.3f} | {overhead} | {os.getloadavg()[0]:.1f} |", flush=True)


if __name__ == "__main__":
    main()
