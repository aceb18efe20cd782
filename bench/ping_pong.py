"""The floor of a lockstep over ROS 2 here: two processes pass one record back and forth.

    . scripts/ros-env && .venv/bin/python bench/ping_pong.py [--round-trips 5000]

A round trip is what one hop of the closed loop costs twice: publish() of a contract record
(Float64MultiArray, the lockstep's reliable, transient-local QoS), its delivery to the other
process, that process's EventsExecutor callback and its publish() of the reply. Both sides start
and spin as the nodes do (msg_schemas.rosnode: init, with its Fast DDS profile; run:
spin_once). Prints round trips/s (wall) and the CPU seconds of both processes per round trip.
`round_trips()` is what bench/closed_loop_speed.py measures beside the loop.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

_SIDE = r"""
import json, resource, sys, time
sys.path.insert(0, sys.argv[1])
import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from msg_schemas.contract import EWH_STATE
from msg_schemas.convert import qos_profile, to_msg
from std_msgs.msg import Float64MultiArray
from msg_schemas.rosnode import init
role, n = sys.argv[2], int(sys.argv[3])
init()  # as the nodes: rclpy.init with the stack's Fast DDS profile
node = Node("bench_" + role)
qos = qos_profile(EWH_STATE.qos)
out_topic, in_topic = ("/bench/ping", "/bench/pong") if role == "ping" else ("/bench/pong", "/bench/ping")
pub = node.create_publisher(Float64MultiArray, out_topic, qos)
state = {"k": 0, "done": False}
values = {f: 0.0 for f in EWH_STATE.fields}

def send(k):
    values["stamp_s"] = float(k)
    pub.publish(to_msg(EWH_STATE, values))

def on_msg(msg):
    k = int(msg.data[0])
    if "cpu" not in state:  # CPU from the first record on, on both sides
        state["cpu"] = time.process_time()
    if role == "pong":
        send(k)
        state["done"] = k >= n
    elif k == state["k"]:
        state["k"] += 1
        if state["k"] > n:
            state["done"] = True
        else:
            send(state["k"])

node.create_subscription(Float64MultiArray, in_topic, on_msg, qos)
executor = EventsExecutor()
executor.add_node(node)
if role == "ping":
    while node.count_subscribers(out_topic) < 1 or node.count_publishers(in_topic) < 1:
        executor.spin_once(timeout_sec=0.05)
    time.sleep(0.5)
    start = time.perf_counter()
    state["cpu"] = time.process_time()
    send(0)
while not state["done"]:
    executor.spin_once(timeout_sec=0.2)
print(json.dumps({"wall_s": time.perf_counter() - start if role == "ping" else None,
                  "cpu_s": time.process_time() - state["cpu"]}), flush=True)
time.sleep(0.3 if role == "ping" else 0.0)
node.destroy_node()
rclpy.try_shutdown()
"""


def round_trips(n: int = 5000, tree: Path = ROOT) -> dict:
    """{round_trips_per_s, cpu_us}: one ping-pong of n round trips; cpu_us is both processes'
    CPU time per round trip (process_time from each side's first record to its last)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    pong = subprocess.Popen([sys.executable, "-c", _SIDE, str(tree), "pong", str(n)], env=env,
                            stdout=subprocess.PIPE, text=True)
    ping = subprocess.run([sys.executable, "-c", _SIDE, str(tree), "ping", str(n)], env=env,
                          capture_output=True, text=True, check=True)
    pong_out, _ = pong.communicate(timeout=60)
    a, b = (json.loads(out.strip().splitlines()[-1]) for out in (ping.stdout, pong_out))
    return {"round_trips_per_s": n / a["wall_s"], "cpu_us": (a["cpu_s"] + b["cpu_s"]) / n * 1e6}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--round-trips", type=int, default=5000)
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    for _ in range(args.repeat):
        r = round_trips(args.round_trips)
        print(f"ping-pong, 2 processes: {r['round_trips_per_s']:7.0f} round trips/s; "
              f"{r['cpu_us']:.0f} us CPU (both processes) per round trip "
              f"(load average {os.getloadavg()[0]:.1f})", flush=True)


if __name__ == "__main__":
    main()
