"""Closed-loop control steps/s: separate processes, one process, and the pure in-process loop.

The ROS runs are not recorded (--no-record): this measures the control loop itself.

Usage: make bench ARGS="--days 30"   (prints figures; asserts nothing)
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ewh_control.simulation import make_scenario, run_in_process  # noqa: E402


def ros_steps_per_s(days: float, one_process: bool, controller: str) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "summary.json"
        cmd = [sys.executable, "-m", "ewh_control.launch", "--days", str(days), "--json", str(out),
               "--no-record", "--controller", controller]
        subprocess.run(cmd + (["--one-process"] if one_process else []), cwd=ROOT, check=True,
                       stdout=subprocess.DEVNULL)
        return json.loads(out.read_text())["steps_per_s"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--days", type=float, default=30.0)
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--controller", default="ppo", help="hc, rbc or ppo (the main job's, default)")
    args = p.parse_args()
    steps = int(args.days * 96)
    print(f"closed loop, {args.controller}, {args.days:g} days = {steps} steps, best of {args.repeat}")
    for label, one in (("separate processes", False), ("one process", True)):
        best = max(ros_steps_per_s(args.days, one, args.controller) for _ in range(args.repeat))
        print(f"  ROS 2, {label:18s} {best:8.0f} steps/s")
    scenario = make_scenario(days=args.days, controller=args.controller)
    best = 0.0
    for _ in range(args.repeat):
        start = time.perf_counter()
        run_in_process(scenario)
        best = max(best, steps / (time.perf_counter() - start))
    print(f"  in-process (no ROS)         {best:8.0f} steps/s")


if __name__ == "__main__":
    main()
