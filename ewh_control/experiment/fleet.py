"""A fleet study: what a feeder sees when many homes run a controller (issue #25, docs/scale.md).

    python -m ewh_control.experiment.fleet --houses 1000 --executor local --out runs/fleet
    python -m ewh_control.experiment.fleet --houses 100000 --executor ray [--address HOST:6379] --out DIR

N households sampled per house from the distributions of fleet_houses (seed S), one simulated
year each (or the first --days), under HC, the RBC at t_RBC = 13 h and the shipped actor greedy,
sharded in chunks of houses (fleet_sim.run_chunk) over local worker processes or Ray tasks
(ewh_control.experiment.executor, as the grid's jobs). The feeder is the sum of every house's
net power per quarter (offtake minus injection). DIR gets fleet.json (the feeder's coincident
peak, diversity factor, evening and PV-hour shapes and the distributions over houses of bill,
MMP and cold draws, per controller), feeder.npz (the feeder series [kW]) and the figures; the
same seed gives the same numbers on either executor and any chunk size.
"""

from __future__ import annotations

import argparse
import io
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from ewh_control.atomic import write_atomically, write_json_atomically
from ewh_control.experiment import fleet_houses as fh
from ewh_control.experiment.executor import EXECUTORS, ExecutorError, make_executor
from ewh_control.experiment.fleet_sim import CONTROLLERS, HOUSE_FIELDS, METRICS, run_chunk, step_tables
from ewh_control.learning.policy import SHIPPED_POLICY

DEFAULT_CHUNK = 250  # houses per task: ~140 MB of series per worker for a year
EVENING_Q = range(17 * 4, 22 * 4)   # local quarters 17:00-22:00
PV_HOURS_Q = range(11 * 4, 15 * 4)  # local quarters 11:00-15:00
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)


def chunk_args(seed: int, houses: int, chunk: int, days: int, checkpoint: str) -> list[tuple]:
    return [(seed, first, min(chunk, houses - first), days, checkpoint) for first in range(0, houses, chunk)]


def run_fleet(seed: int, houses: int, days: int, chunk: int, executor: str, address: str | None = None,
              checkpoint: str = SHIPPED_POLICY, progress: bool = True, workers: int | None = None) -> dict:
    """Run every chunk, then gather them in house order: (the per-house arrays, the feeders,
    timings). The executor is shut down on the way out, Ctrl-C included."""
    from tqdm import tqdm

    jobs = chunk_args(seed, houses, chunk, days, checkpoint)
    wall0 = time.perf_counter()
    results = []
    with make_executor(executor, workers or os.cpu_count() or 1, address) as pool, \
            tqdm(total=len(jobs), unit="chunk", desc=f"fleet ({executor})", disable=not progress) as bar:
        for args in jobs:
            pool.submit(run_chunk, *args)
        for result in pool.as_completed():
            results.append(result)
            bar.update(1)
    wall_s = time.perf_counter() - wall0
    results.sort(key=lambda r: r.first)
    return {"houses": {f: np.concatenate([r.houses[f] for r in results]) for f in HOUSE_FIELDS},
            "metrics": {c: {m: np.concatenate([r.metrics[c][m] for r in results]) for m in METRICS}
                        for c in CONTROLLERS},
            "feeder_mw": {c: np.sum([r.feeder_mw[c] for r in results], axis=0) for c in CONTROLLERS},
            "wall_s": wall_s, "cpu_s": float(sum(r.cpu_s for r in results)), "chunks": len(jobs)}


def _quantiles(values: np.ndarray) -> dict[str, float]:
    return {f"p{round(q * 100)}": float(v) for q, v in zip(QUANTILES, np.quantile(values, QUANTILES))}


def summary(run: dict, seed: int, days: int, chunk: int, executor: str) -> dict:
    """fleet.json: the feeder and the houses' distributions per controller."""
    quarter = step_tables(days)[0]
    n = len(run["houses"]["index"])
    house_years = n * days / 365.0
    controllers = {}
    for c in CONTROLLERS:
        feeder_kw = run["feeder_mw"][c] / 1e6
        m = run["metrics"][c]
        profile = np.array([feeder_kw[quarter == q].mean() for q in range(96)])
        peak = float(feeder_kw.max())
        house_peaks = float(np.sum(m["peak_kw"]))
        controllers[c] = {
            "feeder_peak_kw": peak, "feeder_peak_step": int(np.argmax(feeder_kw)),
            "sum_house_peaks_kw": house_peaks, "diversity_factor": house_peaks / peak if peak > 0 else None,
            "feeder_min_kw": float(feeder_kw.min()), "feeder_energy_kwh": float(feeder_kw.sum() * 0.25),
            "evening_mean_kw": float(profile[list(EVENING_Q)].mean()),
            "pv_hours_mean_kw": float(profile[list(PV_HOURS_Q)].mean()),
            "evening_shape_kw": [float(v) for v in profile[list(EVENING_Q)]],
            "pv_hours_shape_kw": [float(v) for v in profile[list(PV_HOURS_Q)]],
            "mean_bill_eur": float(np.mean(m["bill_eur"])), "mean_mmp_kw": float(np.mean(m["mmp_kw"])),
            "mean_cold_draws": float(np.mean(m["cold_draws"])), "mean_ewh_kwh": float(np.mean(m["ewh_kwh"])),
            "bill_eur": _quantiles(m["bill_eur"]), "mmp_kw": _quantiles(m["mmp_kw"]),
            "cold_draws": _quantiles(m["cold_draws"]),
        }
    h = run["houses"]
    return {
        "houses": n, "days": days, "seed": seed, "chunk": chunk, "executor": executor, "chunks": run["chunks"],
        "start": fh.DEFAULT_START.isoformat(),
        "sampled": {"pv_share": float(np.mean(h["orientation"] >= 0)),
                    "mean_kwp_with_pv": float(h["kwp"][h["kwp"] > 0].mean()) if np.any(h["kwp"] > 0) else 0.0,
                    "mean_load_kwh": float(np.mean(h["load_kwh"])),
                    "mean_draw_l_per_day": float(np.mean(h["draw_l_per_day"])),
                    "tank_l": {f"{t.volume_l:g}": int(np.sum(h["tank"] == j))
                               for j, t in enumerate(fh.tank_catalogue())}},
        "controllers": controllers,
        "wall_s": run["wall_s"], "cpu_s": run["cpu_s"],
        "house_years": house_years,
        "house_years_per_s": house_years / run["wall_s"],          # each house-year runs all three
        "house_years_per_cpu_s": house_years / run["cpu_s"],
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}",
    }


def write_outputs(out: Path, run: dict, result: dict, figures: bool = True) -> None:
    """fleet.json, feeder.npz and the figures, each written atomically."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **{c: run["feeder_mw"][c] / 1e6 for c in CONTROLLERS})
    write_atomically(out / "feeder.npz", buf.getvalue())
    if figures:
        from ewh_control.experiment.fleet_figures import write_figures

        write_figures(out, run, result)
    write_json_atomically(out / "fleet.json", result)


def _whole(name: str, text: str, low: int) -> int:
    """A command-line whole number >= low, or ValueError naming the option."""
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or value < low:
        raise ValueError(f"--{name} must be a whole number >= {low}, got {text!r}")
    return value


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ewh_control.experiment.fleet",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--houses", required=True, help="households N (>= 1)")
    parser.add_argument("--executor", default="local", help=f"one of {', '.join(EXECUTORS)} (default local)")
    parser.add_argument("--out", required=True, type=Path, help="folder for fleet.json, feeder.npz, figures")
    parser.add_argument("--seed", default="0", help="the fleet's seed S (>= 0)")
    parser.add_argument("--address", default=None, help="a Ray cluster to join (else RAY_ADDRESS, else local)")
    parser.add_argument("--chunk", default=str(DEFAULT_CHUNK), help=f"houses per task (default {DEFAULT_CHUNK})")
    parser.add_argument("--days", default="365", help="simulate the first DAYS of the year (1..365, tests)")
    parser.add_argument("--checkpoint", default=SHIPPED_POLICY, help="the learner (default: the shipped actor)")
    parser.add_argument("--no-figures", action="store_true", help="fleet.json and feeder.npz only")
    args = parser.parse_args(argv)
    try:
        houses, chunk = _whole("houses", args.houses, 1), _whole("chunk", args.chunk, 1)
        days, seed = _whole("days", args.days, 1), _whole("seed", args.seed, 0)
        if days > 365:
            raise ValueError(f"--days must be within 1..365, got {days}")
        if args.executor not in EXECUTORS:
            raise ValueError(f"--executor must be one of {', '.join(EXECUTORS)}, got {args.executor!r}")
        if args.address is not None and args.executor != "ray":
            raise ValueError("--address needs --executor ray")
        if args.out.exists() and not args.out.is_dir():
            raise ValueError(f"--out {args.out} exists and is not a folder")
        from ewh_control.experiment.fleet_sim import actor_arrays

        actor_arrays(args.checkpoint)  # fails here, in one line, on an unusable checkpoint
    except (ValueError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    try:
        run = run_fleet(seed, houses, days, chunk, args.executor, args.address, args.checkpoint)
    except ExecutorError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fleet: interrupted; workers stopped, nothing written", file=sys.stderr)
        return 130
    result = summary(run, seed, days, chunk, args.executor)
    write_outputs(args.out, run, result, figures=not args.no_figures)
    for c, r in result["controllers"].items():
        print(f"{c}: feeder peak {r['feeder_peak_kw']:.1f} kW, diversity {r['diversity_factor']:.2f}, "
              f"mean bill {r['mean_bill_eur']:.2f} EUR, MMP {r['mean_mmp_kw']:.3f} kW, "
              f"cold draws {r['mean_cold_draws']:.1f}")
    print(f"{result['house_years']:g} house-years in {result['wall_s']:.1f} s "
          f"({result['house_years_per_s']:.1f}/s, {result['house_years_per_cpu_s']:.2f} per CPU-s); "
          f"{args.out / 'fleet.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
