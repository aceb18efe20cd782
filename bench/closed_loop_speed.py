"""Closed-loop control steps/s, each beside its goal and the ping-pong floor of the same run.

    make bench ARGS="--days 30"            # or: . scripts/ros-env && .venv/bin/python bench/closed_loop_speed.py
    ... bench/closed_loop_speed.py --old a9013b5   # the same figures for an older revision too

Three loops, the shipped PPO agent by default (--controller):
- ROS 2, separate processes (the launcher's default), and ROS 2, one process (--one-process):
  the launcher's own figure (steps from the first record to the last step's tariff, wall time),
  not recorded (--no-record: the control loop itself);
- in-process (ewh_control.simulation.run_in_process, no ROS), after a warm-up run.
Beside each: CPU seconds per step of all its processes. Wall time is what the goals are about,
but on a shared machine it says more about the other jobs than about this code; CPU time per
step is steadier: for the ROS runs it is the difference of two runs' rusage (DAYS and SHORT
days: start-up and imports cancel out), for the in-process loop process_time.

The floor of a lockstep over ROS 2 here, measured in the same run: a 2-process ping-pong of a
contract record (bench/ping_pong.py); the closed loop's step takes three such hops (plant ->
playback -> agent -> plant), so about 2/3 of the round-trip rate bounds it.
Prints figures only; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.ping_pong import round_trips  # noqa: E402

GOALS = {"separate processes": 2000, "one process": 4000, "in-process": 20000}  # steps/s, issue #13

_IN_PROCESS = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
from ewh_control.simulation.in_process import make_scenario, run_in_process
days, controller, repeat = float(sys.argv[2]), sys.argv[3], int(sys.argv[4])
run_in_process(make_scenario(days=1, controller=controller))  # warm-up: loads, compiled kernel
scenario = make_scenario(days=days, controller=controller)
best = None
for _ in range(repeat):
    wall, cpu = time.perf_counter(), time.process_time()
    run_in_process(scenario)
    run = (time.perf_counter() - wall, time.process_time() - cpu)
    best = run if best is None or run[1] < best[1] else best
print(json.dumps({"steps_per_s": len(scenario.house) / best[0],
                  "cpu_us": best[1] / len(scenario.house) * 1e6}))
"""


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def launcher_run(tree: Path, days: float, one_process: bool, controller: str) -> tuple[float, float]:
    """(steps/s as the launcher reports it, CPU s of the launcher and its nodes) of one run."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "summary.json"
        cmd = [sys.executable, "-m", "ewh_control.launch.single", "--days", str(days), "--json", str(out),
               "--no-record", "--controller", controller] + (["--one-process"] if one_process else [])
        cpu = _children_cpu_s()
        subprocess.run(cmd, cwd=tree, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                       env=dict(os.environ, PYTHONPATH=str(tree)))
        return json.loads(out.read_text())["steps_per_s"], _children_cpu_s() - cpu


def ros_figures(tree: Path, days: float, short: float, one_process: bool, controller: str) -> dict:
    """Wall steps/s of a DAYS run, CPU us per step from the DAYS and SHORT runs' difference."""
    fast, cpu_long = launcher_run(tree, days, one_process, controller)
    _, cpu_short = launcher_run(tree, short, one_process, controller)
    return {"steps_per_s": fast, "cpu_us": (cpu_long - cpu_short) / ((days - short) * 96) * 1e6}


def in_process_figures(tree: Path, days: float, controller: str, repeat: int) -> dict:
    out = subprocess.run([sys.executable, "-c", _IN_PROCESS, str(tree), str(days), controller,
                          str(repeat)], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--days", type=float, default=30.0)
    p.add_argument("--short", type=float, default=3.0, help="days of the run whose CPU is subtracted")
    p.add_argument("--repeat", type=int, default=2, help="runs per figure (the best is shown)")
    p.add_argument("--controller", default="ppo", help="hc, rbc or ppo (the shipped PPO agent, default)")
    p.add_argument("--round-trips", type=int, default=5000)
    p.add_argument("--old", default="", help="git revision to measure too, e.g. a9013b5")
    args = p.parse_args()
    print(f"closed loop, {args.controller}, {args.days:g} days = {int(args.days * 96)} steps; best of "
          f"{args.repeat}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"this tree": ROOT}
        if args.old:
            archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.old], check=True,
                                     capture_output=True).stdout
            subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
            trees[args.old] = Path(tmp)
        floor = max((round_trips(args.round_trips) for _ in range(args.repeat)),
                    key=lambda r: r["round_trips_per_s"])
        print(f"  floor: 2-process ping-pong {floor['round_trips_per_s']:8.0f} round trips/s "
              f"({floor['cpu_us']:.0f} us CPU each); 3 hops a step bound the loop near "
              f"{floor['round_trips_per_s'] * 2 / 3:.0f} steps/s", flush=True)
        for label, one in (("separate processes", False), ("one process", True), ("in-process", None)):
            for name, tree in trees.items():
                runs = [in_process_figures(tree, args.days, args.controller, 2) if one is None
                        else ros_figures(tree, args.days, args.short, one, args.controller)
                        for _ in range(args.repeat)]
                best = max(runs, key=lambda r: r["steps_per_s"])
                cpu = min(r["cpu_us"] for r in runs)
                goal = GOALS[label]
                print(f"  {label:18s} {name:>10s}: {best['steps_per_s']:8.0f} steps/s (goal {goal:,}: "
                      f"{best['steps_per_s'] / goal:4.0%}), {cpu:6.0f} us CPU per step "
                      f"(= {1e6 / cpu:6.0f} steps per CPU-second); load {os.getloadavg()[0]:.1f}",
                      flush=True)
                time.sleep(0.5)


if __name__ == "__main__":
    main()
