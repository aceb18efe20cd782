"""Tank step speed: the compiled step (ewh_sim.tank_kernel) beside the numpy step it replaced.

    .venv/bin/python bench/tank_step.py [--steps 200] [--repeat 7] [--agents 1,10,50,200]

Inputs are real: each tank gets the draw series of a built-in house (training, house1..5, at
staggered offsets) and a random policy under the backup H (Eq. 10), so about a fifth of the tanks
draw in a step and some reach the cut-out. Figures are medians over REPEAT runs of STEPS steps,
wall time and this thread's CPU time (the CPU figure is steadier on a shared machine). Also: the
one-off cost of numba (import, first compile into an empty cache, load from the cache, each in a
fresh process) and env-steps/s of EWHVecEnv for 1, 10, 50, 200 agents with either step.
Prints only; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.numpy_tank import numpy_step  # noqa: E402
from ewh_control.learning.env import EWHVecEnv  # noqa: E402
from ewh_sim.comfort import ComfortBand, backup_action  # noqa: E402
from ewh_sim.datasets import builtin_house  # noqa: E402
from ewh_sim.tank import TankParams, TwoLayerTank  # noqa: E402

HOUSES = ("training", "house1", "house2", "house3", "house4", "house5")


def inputs(n: int, steps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(policy proposals, draws), shape (steps, n): house draws at staggered offsets."""
    series = [builtin_house(h).draw_l for h in HOUSES]
    rng = np.random.default_rng(seed)
    draws = np.empty((steps, n))
    for i in range(n):
        s = series[i % len(series)]
        start = int(rng.integers(0, s.size - steps))
        draws[:, i] = s[start:start + steps]
    draws = np.minimum(draws, TankParams().max_draw_l_per_step)
    return rng.integers(0, 2, (steps, n)), draws


def time_steps(step, n: int, proposals: np.ndarray, draws: np.ndarray, repeat: int) -> tuple[float, float]:
    """Median (wall, CPU) seconds per step of `step(tank, u, draw)` over `repeat` runs."""
    band = ComfortBand()
    walls, cpus = [], []
    for _ in range(repeat):
        tank = TwoLayerTank(n=n, t_init_c=55.0)
        us = [None] * len(draws)
        t0, c0 = time.perf_counter(), time.thread_time()
        for k in range(len(draws)):
            us[k] = backup_action(tank.t_bottom_c, proposals[k], band)
            step(tank, us[k], draws[k])
        c1, t1 = time.thread_time(), time.perf_counter()
        # the backup's cost is not the step's: time it alone and take it off
        t2, c2 = time.perf_counter(), time.thread_time()
        for k in range(len(draws)):
            backup_action(tank.t_bottom_c, proposals[k], band)
        c3, t3 = time.thread_time(), time.perf_counter()
        walls.append(((t1 - t0) - (t3 - t2)) / len(draws))
        cpus.append(((c1 - c0) - (c3 - c2)) / len(draws))
    return float(np.median(walls)), float(np.median(cpus))


def numba_costs() -> dict[str, tuple[float, float]]:
    """(wall, CPU) seconds, each in a fresh process: import numba; compile into an empty cache;
    load from that cache."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))

    def run(before: str, mod: str, extra: dict) -> tuple[float, float]:
        code = (f"{before}; import time; t, c = time.perf_counter(), time.process_time(); "
                f"import {mod}; print(time.perf_counter() - t, time.process_time() - c)")
        r = subprocess.run([sys.executable, "-c", code], env={**env, **extra}, capture_output=True,
                           text=True, check=True)
        wall, cpu = r.stdout.split()
        return float(wall), float(cpu)

    out = {"import numba": run("import numpy", "numba", {})}
    with tempfile.TemporaryDirectory() as cache:
        out["first compile (empty cache)"] = run("import numpy, numba", "ewh_sim.tank_kernel",
                                                 {"NUMBA_CACHE_DIR": cache})
        out["load from cache"] = run("import numpy, numba", "ewh_sim.tank_kernel",
                                     {"NUMBA_CACHE_DIR": cache})
    return out


def env_steps_per_s(n_agents: int, steps: int, old: bool) -> float:
    house = builtin_house("training", days=max(2, steps // 96 + 1))
    env = EWHVecEnv([house] * n_agents)
    if old:
        env.tank.step = lambda on, draw: numpy_step(env.tank, on, draw)
    rng = np.random.default_rng(0)
    proposals = rng.integers(0, 2, (steps, n_agents)).astype(np.int8)
    t0 = time.thread_time()
    for k in range(steps):
        env.state()
        env.step(proposals[k])
    return steps * n_agents / (time.thread_time() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeat", type=int, default=7)
    p.add_argument("--sizes", default="1,64,4096")
    p.add_argument("--agents", default="1,10,50,200", help="env-steps/s for these agent counts ('' skips)")
    args = p.parse_args()
    print(f"tank step, {args.steps} steps x {args.repeat} repeats, medians; load {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} CPUs")
    print(f"{'N':>6} {'numpy us/step':>14} {'compiled us/step':>17} {'numpy M/s':>10} "
          f"{'compiled M/s':>13} {'speed-up':>9}   (wall | CPU)")
    TwoLayerTank().step(0, 0.0)  # load the kernel before timing
    for n in (int(s) for s in args.sizes.split(",")):
        proposals, draws = inputs(n, args.steps)
        old = time_steps(numpy_step, n, proposals, draws, args.repeat)
        new = time_steps(TwoLayerTank.step, n, proposals, draws, args.repeat)
        for label, o, w in (("wall", old[0], new[0]), ("CPU", old[1], new[1])):
            print(f"{n:>6} {o * 1e6:>14.1f} {w * 1e6:>17.1f} {n / o / 1e6:>10.2f} {n / w / 1e6:>13.2f} "
                  f"{o / w:>8.1f}x   {label}")
    for name, (wall, cpu) in numba_costs().items():
        print(f"numba {name}: {wall:.2f} s wall, {cpu:.2f} s CPU")
    if args.agents:
        print("EWHVecEnv env-steps/s per CPU second (state + step, random proposals), "
              "numpy step | compiled step")
        for a in (int(s) for s in args.agents.split(",")):
            steps = max(96, min(2000, 200_000 // a))
            print(f"  {a:>4} agents: {env_steps_per_s(a, steps, True):>12,.0f} | "
                  f"{env_steps_per_s(a, steps, False):>12,.0f}")


if __name__ == "__main__":
    main()
