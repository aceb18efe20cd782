"""Building EWHVecEnv for N houses: the per-house construction it replaced beside today's.

    .venv/bin/python bench/env_build.py [--days 5] [--repeat 5] [--sizes 1,64,4096]

N copies of one built-in house, as the trainer lays out agents x envs. The old construction
(kept here only) computed the forecast features (Eq. 8-9) and the quarter t (Eq. 7) per house
with Python datetime calls per step; EWHVecEnv now computes them once per distinct house and
calendar. Both results are compared value for value. Medians over REPEAT builds; the one-off
numba load of the first tank in a process is timed apart. Prints only.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ewh_control.learning.env import EWHVecEnv  # noqa: E402
from ewh_control.learning.mdp import quarter_of_day  # noqa: E402
from ewh_sim.datasets import builtin_house  # noqa: E402
from ewh_sim.forecast import house_forecast_features  # noqa: E402
from ewh_sim.tank import TankParams, TwoLayerTank  # noqa: E402


def old_series(houses, tank: TankParams = TankParams(), forecast: str = "perfect") -> dict:
    """The per-step series as EWHVecEnv built them before: every house on its own."""
    n_steps = len(houses[0])
    stamps = [h.start_s + h.step_s * np.arange(n_steps) for h in houses]
    features = [house_forecast_features(h, forecast) for h in houses]
    return {"stamp_s": np.stack(stamps), "pv_w": np.stack([h.pv_w for h in houses]),
            "load_w": np.stack([h.load_w for h in houses]),
            "draw_l": np.minimum(np.stack([h.draw_l for h in houses]), tank.max_draw_l_per_step),
            "f_e": np.stack([f[0] for f in features]), "f_p_w": np.stack([f[1] for f in features]),
            "quarter": np.stack([quarter_of_day(s) for s in stamps])}


def median_s(fn, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--days", type=int, default=5, help="days per house (5 = one PPO rollout)")
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--sizes", default="1,64,4096")
    args = p.parse_args()
    t0 = time.perf_counter()
    TwoLayerTank()
    print(f"first tank in this process (numba import + kernel load): {time.perf_counter() - t0:.2f} s")
    house = builtin_house("training", days=args.days)
    print(f"EWHVecEnv build, {args.days} days = {len(house)} steps per house, medians of "
          f"{args.repeat}; load {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"{'N':>6} {'per house (old) s':>18} {'per distinct house (new) s':>27} {'speed-up':>9}  values")
    for n in (int(s) for s in args.sizes.split(",")):
        houses = [house] * n
        old_s, old = median_s(lambda: old_series(houses), max(1, args.repeat if n < 4096 else 3))
        new_s, env = median_s(lambda: EWHVecEnv(houses), args.repeat)
        same = all(np.array_equal(getattr(env, name), value) for name, value in old.items())
        print(f"{n:>6} {old_s:>18.3f} {new_s:>27.3f} {old_s / new_s:>8.0f}x  "
              f"{'equal' if same else 'DIFFERENT'}")


if __name__ == "__main__":
    main()
