"""Recorder throughput end to end: a publisher floods records, the recorder (own process) writes MCAP.

Usage: . scripts/ros-env && .venv/bin/python bench/recording_throughput.py [--messages N] [--repeat R]

The publisher sends N records round-robin over the five record topics of the contract, as fast
as publish() returns, and waits until the recorder acknowledged them all; the recorder is then
stopped with SIGINT and the figures are read back from the MCAP: how many arrived, and the
recorder's rate over its own receive times (first to last log_time). Prints figures only.
"""

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import rclpy  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.node import Node  # noqa: E402

from ewh_control.recording.bag_reader import read_log  # noqa: E402
from msg_schemas.contract import RECORDS  # noqa: E402
from msg_schemas.convert import to_msg  # noqa: E402
from msg_schemas.rosnode import record_publisher  # noqa: E402


def one_run(n: int, folder: Path) -> dict:
    path = folder / "bench_0.mcap"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    recorder = subprocess.Popen([sys.executable, "-m", "ewh_control.recording.recorder_node", "--ros-args",
                                 "-p", f"output:={path}",
                                 "-p", "topics:=" + ",".join(r.topic for r in RECORDS)],
                                cwd=ROOT, env=env, stdout=subprocess.DEVNULL)
    node = Node("flood")
    pubs = [record_publisher(node, r) for r in RECORDS]
    deadline = time.monotonic() + 30
    while min(p.get_subscription_count() for p in pubs) < 1:
        if time.monotonic() > deadline:
            raise SystemExit("the recorder did not subscribe within 30 s")
        time.sleep(0.05)
    msgs = [[to_msg(r, {f: float(k) for f in r.fields}) for k in range(n // len(RECORDS) + 1)]
            for r in RECORDS]
    start = time.monotonic()
    first_ns = time.time_ns()
    for k in range(n):
        i = k % len(RECORDS)
        while True:
            try:
                pubs[i].publish(msgs[i][k // len(RECORDS)])
                break
            except Exception:  # RCLError 'cannot publish data' under pressure: retry
                time.sleep(0.001)
    published_s = time.monotonic() - start
    acked = all(p.wait_for_all_acked(Duration(seconds=60)) for p in pubs)
    acked_s = time.monotonic() - start
    time.sleep(0.5)  # acknowledged is received, not yet written: let the callbacks run
    recorder.send_signal(signal.SIGINT)
    recorder.wait(timeout=60)
    node.destroy_node()
    log_times = [m.log_time_ns for m in read_log(path)]
    return {"sent": n, "arrived": len(log_times), "acked": acked, "publish_per_s": n / published_s,
            "acked_per_s": n / acked_s,
            "recorder_per_s": (len(log_times) - 1) / ((log_times[-1] - log_times[0]) / 1e9),
            "end_to_end_per_s": len(log_times) / ((log_times[-1] - first_ns) / 1e9),
            "mcap_bytes": path.stat().st_size}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--messages", type=int, default=50_000, help="records per run (default 50000)")
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    rclpy.init()
    print(f"recorder throughput, {args.messages} records over {len(RECORDS)} topics, "
          f"recorder in its own process, {args.repeat} run(s)")
    try:
        for i in range(args.repeat):
            with tempfile.TemporaryDirectory() as tmp:
                r = one_run(args.messages, Path(tmp))
            print(f"  run {i + 1}: arrived {r['arrived']}/{r['sent']} (lost {r['sent'] - r['arrived']}), "
                  f"publish {r['publish_per_s']:,.0f}/s, all acked {r['acked_per_s']:,.0f}/s, "
                  f"recorder {r['recorder_per_s']:,.0f} msg/s, end to end {r['end_to_end_per_s']:,.0f} msg/s, "
                  f"{r['mcap_bytes'] / r['arrived']:.0f} B/msg on disk")
    finally:
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
