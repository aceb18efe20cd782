"""Household playback from a recording: answers each /clock step start with the logged inputs.

    python -m ewh_control.recording.log_playback_node --ros-args -p recording:=RUN.mcap
    (also `replay --ros-args -p recording:=RUN.mcap`)

`replay --inputs-only` runs it in place of the household playback, so a new controller meets
recorded conditions; the inputs are ewh_control.recording.replay_core.household_inputs.
"""

from __future__ import annotations

from pathlib import Path

from rclpy.node import Node

from ewh_control.recording.bag import RecordingError
from ewh_control.recording.replay_core import household_inputs
from msg_schemas.contract import HOUSEHOLD
from msg_schemas.convert import to_msg
from msg_schemas.rosnode import clock_subscription, declare, parameters_declared, record_publisher, run


class LogPlaybackNode(Node):
    def __init__(self, **kwargs):
        super().__init__("household_playback", **kwargs)
        path = declare(self, "recording", "", "recorded run (.mcap) whose household inputs to play")
        recorded_ns = declare(self, "recorded_namespace", "", "the recorded loop's namespace, for a "
                              "recording of several (empty: the recording's only one)")
        parameters_declared(self)
        if not path:
            raise ValueError("parameter recording must name a recorded run (.mcap)")
        try:
            self.inputs = household_inputs(Path(path), warn=self.get_logger().warning,
                                           namespace=recorded_ns or None)
        except RecordingError as err:
            raise ValueError(f"parameter recording: {err}") from None
        self.household_pub = record_publisher(self, HOUSEHOLD)
        self.clock_sub = clock_subscription(self, self.on_clock)

    def on_clock(self, stamp: float) -> None:
        values = self.inputs.get(stamp)
        if values is None:
            self.get_logger().error(f"/clock {stamp:.3f}: no household inputs recorded for this step",
                                    throttle_duration_sec=5.0)
            return
        self.household_pub.publish(to_msg(HOUSEHOLD, values))


def main(args=None) -> None:
    run(LogPlaybackNode, args)


if __name__ == "__main__":
    main()
