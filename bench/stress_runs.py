"""Recorded 7-day runs under load, N times: how many finish identical to the in-process run.

Each run is the launcher's (separate processes, recorded, hc) beside `--hogs` busy loops, with
one node reniced to 19 once the loop runs; the reniced node rotates over recorder, agent, tariff
monitor, playback and plant. A run counts as identical when it exits 0, every trace field and the
bill equal the in-process run, no step was decided other than by the agent, and the recording
holds every step of every topic (the checks of tests/test_stress.py, which this reuses).

Usage: . scripts/ros-env && .venv/bin/python bench/stress_runs.py --runs 20   (asserts nothing)
"""

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from test_stress import Probe, child, launch, renice, run_problems, start_hogs, stop_hogs  # noqa: E402

SLOW_NODES = ("ewh_control.recording.recorder_node", "ewh_control.agent.node",
              "tariff_monitor.monitor_node", "ewh_sim.playback_node", "ewh_sim.plant_node")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=20)
    p.add_argument("--days", type=int, default=7)
    p.add_argument("--hogs", type=int, default=2, help="busy-loop processes beside the runs")
    p.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "42")))
    args = p.parse_args()
    os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    print(f"{args.runs} recorded runs of {args.days} days (hc) beside {args.hogs} busy loops, one "
          f"node reniced to 19 per run; load average {os.getloadavg()[0]:.1f}", flush=True)
    identical = 0
    hogs = start_hogs(args.hogs)
    try:
        for i in range(args.runs):
            slow = SLOW_NODES[i % len(SLOW_NODES)]
            start = time.monotonic()
            probe = Probe()  # one per run: no record of the last run counts for this one
            try:
                with tempfile.TemporaryDirectory() as tmp:
                    runs = Path(tmp)
                    proc = launch(args.domain_id, runs, days=args.days)
                    probe.spin_until("the first steps", lambda: len(probe.powers) >= 10, proc)
                    renice(child(proc, slow))
                    problems = run_problems(runs, proc, days=args.days)
            finally:
                probe.close()
            identical += not problems
            print(f"run {i + 1:2d}: {slow.rsplit('.', 1)[1]:13s} reniced: "
                  f"{'identical' if not problems else 'DIFFERENT: ' + problems[0]} "
                  f"({time.monotonic() - start:.0f} s, load {os.getloadavg()[0]:.1f})", flush=True)
            if problems:
                print("\n".join(problems[1:]), flush=True)
    finally:
        stop_hogs(hogs)
    print(f"{identical} of {args.runs} runs identical to the in-process run")
    return 0


if __name__ == "__main__":
    sys.exit(main())
