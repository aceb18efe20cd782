"""The experiment grid's quick preset on each executor: wall time, and whether the rows agree.

Each run is a fresh `python -m ewh_control.experiment.grid --preset quick` process on an empty work
folder (nothing cached), one after the other on this machine:
- local: `--executor local --jobs N`, N worker processes;
- ray: `--executor ray --jobs N`, a local Ray instance of N CPUs started and shut down by the grid;
- ray-2-nodes (with --cluster): `--executor ray --address` of a simulated cluster of two nodes of
  N/2 CPUs on this machine (ray.cluster_utils.Cluster, started here before the clock starts).
Printed per run: the process's wall time (start-up, Ray's too, and the report included), the
grid's jobs alone (versions.json grid_wall_s) and the rows of runs.csv that differ from the local
run's, timing columns aside. The optimum's proven bound (optimum_bound) is solved under a wall-clock
time limit per day MILP, so its bill may differ between any two runs on a loaded machine.

Usage: .venv/bin/python bench/grid_executors.py [--jobs 2] [--cluster]
(prints figures; asserts nothing)
"""

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TIMING = {"solve_cpu_s", "decision_cpu_ms_median", "decision_cpu_ms_p99"}


def rows(path: Path) -> dict[tuple, dict]:
    with open(path, newline="") as f:
        return {(r["house"], r["controller"], r["run"]): {k: v for k, v in r.items() if k not in TIMING}
                for r in csv.DictReader(f)}


def run(folder: Path, env: dict, *args: str) -> tuple[float, float]:
    """(process wall s, the grid's jobs wall s) of one quick grid in `folder`."""
    cmd = [sys.executable, "-m", "ewh_control.experiment.grid", "--preset", "quick",
           "--work", str(folder / "work"), "--out", str(folder / "out"), *args]
    started = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, env=env, check=True, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - started
    return wall, json.loads((folder / "out" / "versions.json").read_text())["grid_wall_s"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    p.add_argument("--cluster", action="store_true", help="also on a simulated 2-node Ray cluster")
    args = p.parse_args()
    base = Path(tempfile.mkdtemp(prefix="grid-bench-"))
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    results, cluster = {}, None
    try:
        for name, extra in (("local", ["--executor", "local"]), ("ray", ["--executor", "ray"])):
            results[name] = run(base / name, env, *extra, "--jobs", str(args.jobs))
        if args.cluster:
            os.environ["RAY_TMPDIR"] = str(base)  # the cluster's session folder: removed below
            from ray.cluster_utils import Cluster

            node = {"num_cpus": max(1, args.jobs // 2), "node_ip_address": "127.0.0.1"}
            cluster = Cluster(initialize_head=True, head_node_args={**node, "include_dashboard": False})
            cluster.add_node(**node)
            cluster.wait_for_nodes()
            results["ray-2-nodes"] = run(base / "ray-2-nodes", env, "--executor", "ray",
                                         "--address", cluster.address)
        reference = rows(base / "local" / "out" / "runs.csv")
        print(f"quick grid, {args.jobs} jobs/CPUs, {os.cpu_count()} cores")
        print(f"{'executor':<12} {'wall s':>8} {'jobs s':>8} {'vs local':>9}  rows unlike local's")
        for name, (wall, jobs_s) in results.items():
            other = rows(base / name / "out" / "runs.csv")
            differ = sorted({k[1] for k in reference.keys() | other.keys() if other.get(k) != reference.get(k)})
            overhead = 100 * (wall / results["local"][0] - 1)
            print(f"{name:<12} {wall:8.1f} {jobs_s:8.1f} {overhead:+8.1f}%  {', '.join(differ) or 'none'}")
    finally:
        if cluster is not None:
            cluster.shutdown()
        shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
