"""The playback node on a measured data file: it plays the file's steps, or refuses it at start-up."""

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ewh_sim.importer import read_household

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "ewh_sim" / "data" / "example_measured.csv"


def test_playback_publishes_the_file_values_for_the_stamps_clock_asks(ros_domain):
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from ewh_sim.playback_node import PlaybackNode
    from msg_schemas.contract import HOUSEHOLD
    from msg_schemas.convert import clock_msg
    from msg_schemas.rosnode import clock_publisher, record_subscription

    data = read_household(EXAMPLE)
    asked = [0, 100, 101, len(data) - 1]  # the first step, around the October change, the last
    rclpy.init()
    nodes = []
    try:
        playback = PlaybackNode(parameter_overrides=[Parameter("house", value=str(EXAMPLE)),
                                                     Parameter("days", value=0)])
        probe = Node("clock_probe")
        nodes = [playback, probe]
        got = {}
        clock = clock_publisher(probe)
        probe.sub = record_subscription(probe, HOUSEHOLD, lambda v: got.setdefault(v["stamp_s"], v))
        executor = EventsExecutor()
        for node in nodes:
            executor.add_node(node)
        deadline = time.monotonic() + 15
        for k in asked:
            stamp = data.stamp_s(k)
            while stamp not in got and time.monotonic() < deadline:
                clock.publish(clock_msg(stamp))  # again until answered: /clock keeps depth 1
                executor.spin_once(timeout_sec=0.1)
            assert stamp in got, f"no household inputs for step {k}"
            values = got[stamp]
            assert (values["pv_w"], values["load_w"], values["draw_l"]) == (
                data.pv_w[k], data.load_w[k], data.draw_l[k])
        assert len(playback.data) == len(data) and np.sum(data.draw_l) > 0
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()


@pytest.mark.parametrize("content, named", [
    ("timestamp,pv_w,load_w,draw_l\n2021-06-01T00:00:00+02:00,0,500,0\n2021-06-01T00:05", "truncated"),
    (None, "no such file"),
])
def test_playback_refuses_a_broken_file_at_start_up(ros_domain, tmp_path, content, named):
    path = tmp_path / "bad.csv"
    if content is not None:
        path.write_text(content)
    out = subprocess.run([sys.executable, "-m", "ewh_sim.playback_node", "--ros-args", "-p",
                          f"house:={path}"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 2, out.stderr
    assert str(path) in out.stderr and named in out.stderr and "Traceback" not in out.stderr
