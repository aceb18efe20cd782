"""Agent node with the shipped PPO policy: resident memory and time per decision, torch vs numpy.

Each policy runs in a fresh agent-node process (an rclpy AgentNode, controller ppo, the shipped
expert actor) that decides a whole simulated year of real observations (a closed-loop year of the
house, computed first in this process) through `decide`, as the node does each step:
- torch: the trainer's torch actor (checkpoint.load_policy), the agent's policy before the numpy one;
- numpy: the agent's greedy policy now (ewh_control.learning.numpy_policy), no torch in the process.
Memory is /proc/self/status VmRSS after the year and VmHWM (peak); decision times are p50/p99 of
per-call perf_counter_ns (wall: includes being preempted on a busy machine) and thread_time_ns
(this thread's CPU). Both processes must take the same decisions (checked, not timed).

Usage: . scripts/ros-env && .venv/bin/python bench/agent_decision.py [--days 365] [--house default]
(prints figures; asserts nothing but equal decisions)
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

OBS_FIELDS = ("stamp_s", "t_backup_c", "t_mean_c", "pv_w", "load_w", "u_prev", "f_e", "f_p_w")
HEAVY = ("torch", "pandas", "pyarrow", "pvlib", "matplotlib", "scipy")


def memory_kb() -> dict[str, int]:
    """VmRSS (now) and VmHWM (peak) of this process [kB]."""
    out = {}
    with open("/proc/self/status") as f:
        for line in f:
            key, _, value = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                out[key] = int(value.split()[0])
    return out


def child(backend: str, obs_file: str) -> None:
    """One agent node process: build it, decide every observation, print the figures as JSON."""
    start_kb = memory_kb()["VmRSS"]
    import rclpy
    from rclpy.parameter import Parameter

    from ewh_control.agent.node import AgentNode
    from ewh_control.control.decision import Observation, decide

    rclpy.init()
    node = AgentNode(parameter_overrides=[Parameter("controller", value="ppo")])
    if backend == "torch":
        from ewh_control.learning.checkpoint import load_policy

        object.__setattr__(node.controller, "_policy", load_policy(node.controller.checkpoint,
                                                                    agent=node.controller.agent))
    built_kb = memory_kb()["VmRSS"]
    with np.load(obs_file) as z:
        rows = np.column_stack([z[f] for f in OBS_FIELDS])  # 2 MB: the RSS stays the node's

    def observation(k: int) -> Observation:  # plain floats, as the node gets them from a message
        values = rows[k].tolist()
        return Observation(*values[:5], int(values[5]), *values[6:])

    for k in range(200):  # warm-up
        decide(node.controller, observation(k), node.band)
    n = len(rows)
    wall_ns, cpu_ns, u_policy = np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.int8)
    wall, cpu = time.perf_counter_ns, time.thread_time_ns
    for k in range(n):
        obs = observation(k)
        w0, c0 = wall(), cpu()
        d = decide(node.controller, obs, node.band)
        cpu_ns[k], wall_ns[k] = cpu() - c0, wall() - w0
        u_policy[k] = d.u_policy
    mem = memory_kb()
    node.destroy_node()
    rclpy.try_shutdown()
    print(json.dumps({"backend": backend, "start_kb": start_kb, "built_kb": built_kb, **mem,
                      **{f"{kind}_{q}_us": float(np.percentile(ns, q)) / 1e3
                         for kind, ns in (("wall", wall_ns), ("cpu", cpu_ns)) for q in (50, 99)},
                      "wall_mean_us": float(wall_ns.mean()) / 1e3,
                      "heavy": [m for m in HEAVY if m in sys.modules],
                      "u_policy": u_policy.tolist()}))


def year_of_observations(house: str, days: float, path: Path) -> int:
    """A closed-loop run of the shipped policy on `house`: every step's agent observation."""
    from ewh_control.simulation.in_process import make_scenario, run_in_process

    trace = run_in_process(make_scenario(house, days=days, controller="ppo")).trace
    u_prev = np.concatenate([[0.0], trace.u[:-1]])
    np.savez(path, **{f: (u_prev if f == "u_prev" else getattr(trace, f)) for f in OBS_FIELDS})
    return len(u_prev)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--days", type=float, default=365.0)
    p.add_argument("--house", default="default")
    p.add_argument("--child", choices=("torch", "numpy"), help=argparse.SUPPRESS)
    p.add_argument("--obs", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        child(args.child, args.obs)
        return
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    with tempfile.TemporaryDirectory() as tmp:
        obs = Path(tmp) / "observations.npz"
        n = year_of_observations(args.house, args.days, obs)
        print(f"agent node, ppo (shipped expert actor), {n} decisions of house {args.house!r}, "
              "each policy in a fresh process")
        results = {}
        for backend in ("torch", "numpy"):
            out = subprocess.run([sys.executable, __file__, "--child", backend, "--obs", str(obs)],
                                 cwd=ROOT, check=True, capture_output=True, text=True).stdout
            results[backend] = json.loads(out.strip().splitlines()[-1])
    print(f"  {'policy':8s} {'RSS MB':>7s} {'peak MB':>7s} {'built MB':>8s} | decision [ms]: "
          f"{'p50':>6s} {'p99':>6s} {'mean':>6s} | CPU {'p50':>6s} {'p99':>6s} | heavy modules")
    for backend, r in results.items():
        print(f"  {backend:8s} {r['VmRSS'] / 1024:7.1f} {r['VmHWM'] / 1024:7.1f} "
              f"{r['built_kb'] / 1024:8.1f} |                {r['wall_50_us'] / 1e3:6.3f} "
              f"{r['wall_99_us'] / 1e3:6.3f} {r['wall_mean_us'] / 1e3:6.3f} |     "
              f"{r['cpu_50_us'] / 1e3:6.3f} {r['cpu_99_us'] / 1e3:6.3f} | {', '.join(r['heavy']) or '-'}")
    print(f"  interpreter at start: {results['numpy']['start_kb'] / 1024:.1f} MB")
    same = results["torch"]["u_policy"] == results["numpy"]["u_policy"]
    print(f"  same decisions at every step: {same}")
    if not same:
        sys.exit("the torch and numpy policies decided differently")


if __name__ == "__main__":
    main()
