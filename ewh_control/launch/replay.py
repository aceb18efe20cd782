"""Replay a recorded run on its original topics, or feed its household inputs to a live loop.

    python -m ewh_control.launch.replay RUN.mcap [--rate R | --fast] [--topics T1,T2]
    python -m ewh_control.launch.replay RUN.mcap --inputs-only [simulate options, e.g. --controller hc]

Plain replay republishes every message at its recorded (receive) time, scaled by --rate, or as
fast as possible with --fast; either way in recorded order, which keeps each topic's records in
step order (what the nodes' StepJoin needs). /clock is driven from the recording. Messages are
decoded from the log with mcap_ros2 and published as typed messages built by msg_schemas; one
that does not decode or has another schema is skipped with a warning naming its topic and log
time, never published.

--inputs-only runs the closed loop as `simulate` does (plant, agent, tariff monitor, recording)
with the household playback replaced by the log's /household/inputs, so a new controller meets
recorded conditions (ewh_control.recording.log_playback_node, which `replay --ros-args -p
recording:=RUN.mcap` runs alone).

A recording of a namespaced loop is replayed in its namespace; of a recording of several loops,
`--recorded-namespace NS` picks one.

The schedule, what is skipped and the recorded house are ewh_control.recording.replay_core's;
this module is the ROS wiring and the command line.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.duration import Duration
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray

from ewh_control.recording import log_playback_node
from ewh_control.recording.bag import RECORD_BY_TOPIC, RecordingError, contract_topics
from ewh_control.recording.bag_reader import read_log, recording_namespace
from ewh_control.recording.replay_core import ReplaySchedule, household_inputs, parse_args, recorded_house
from msg_schemas.contract import CLOCK
from msg_schemas.convert import clock_msg, qos_profile, to_msg
from msg_schemas.rosnode import run

TICK_S = 0.002
PUBLISH_RETRIES = 50  # a reliable writer under pressure may refuse a sample for a moment


class ReplayNode(Node):
    """Publish a recording's messages on their topics; `done` once all are out and acknowledged."""

    def __init__(self, path: Path, rate: float = 1.0, fast: bool = False,
                 topics: list[str] | None = None, wait_s: float = 5.0,
                 recorded_namespace: str | None = None, **kwargs):
        super().__init__("replay", **kwargs)
        self.schedule = ReplaySchedule(read_log(path, topics, recorded_namespace), time.monotonic(),
                                       rate, fast, wait_s)
        self.pubs = {}
        for topic, spec in contract_topics(topics).items():
            msg_type = Clock if topic == CLOCK.topic else Float64MultiArray
            self.pubs[topic] = self.create_publisher(msg_type, topic, qos_profile(spec.qos))
        self.done = False
        self.timer = self.create_timer(TICK_S, self.on_tick, clock=RosClock(clock_type=ClockType.STEADY_TIME))

    def on_tick(self) -> None:
        """Publish what is due (once someone listens, or wait_s passed); finish at the end."""
        def listening() -> bool:
            return any(p.get_subscription_count() for p in self.pubs.values())
        for kind, item in self.schedule.due(time.monotonic(), listening):
            if kind == "publish":
                self.publish(item)
            else:
                self.get_logger().warning(item)
        if self.schedule.finished:
            self.finish()

    def publish(self, m) -> None:
        msg = clock_msg(m.value) if m.topic == CLOCK.topic else to_msg(RECORD_BY_TOPIC[m.topic], m.value)
        for _ in range(PUBLISH_RETRIES):
            try:
                self.pubs[m.topic].publish(msg)
                break
            except _rclpy.RCLError:  # 'cannot publish data' while the writer's queue is full
                time.sleep(0.01)
        else:
            self.get_logger().error(f"could not publish {m.where()}: the middleware kept refusing it")
            return
        self.schedule.sent(m.topic)

    def finish(self) -> None:
        """Wait until every subscriber has every message (a publisher's tail is lost otherwise)."""
        self.timer.cancel()
        for topic, pub in self.pubs.items():
            if self.schedule.published[topic] and not pub.wait_for_all_acked(Duration(seconds=10)):
                self.get_logger().warning(f"{topic}: not every subscriber acknowledged the replay")
        self.done = True


def replay(path: Path, rate: float, fast: bool, topics: list[str] | None, wait_s: float,
           recorded_ns: str | None = None) -> int:
    """Publish the recording in its loop's namespace, until it is all out or SIGINT/SIGTERM;
    status 1 if any was skipped."""
    ns = recording_namespace(path, recorded_ns)
    node = run(lambda: ReplayNode(path, rate=rate, fast=fast, topics=topics, wait_s=wait_s,
                                  recorded_namespace=ns, namespace=ns), [],
               done=lambda node: node.done)
    print(node.schedule.report())
    if node.schedule.error:
        print(f"error: {node.schedule.error}", file=sys.stderr)
    return 1 if node.schedule.error or node.schedule.skipped else 0


def inputs_only(path: Path, simulate_argv: list[str], recorded_ns: str | None = None) -> int:
    """The closed loop on the recording's household inputs (the launcher's options apply)."""
    from ewh_control.launch import single as launch
    from ewh_control.simulation.in_process import Scenario

    args = launch.parse_args(simulate_argv)
    warn = lambda w: print(f"WARNING: {w}", file=sys.stderr)  # noqa: E731
    house = recorded_house(path, household_inputs(path, warn=warn, namespace=recorded_ns))
    scenario = Scenario(house=house, controller=args.controller, controller_params=dict(args.param))
    args.days = len(house) * house.step_s / 86400.0
    launch.setup_environment(args)
    nodes = {**launch.NODES, "playback": ("ewh_control.recording.log_playback_node", "LogPlaybackNode")}
    return launch.simulate(scenario, args, "replay", nodes=nodes,
                           playback_params={"recording": str(path.resolve()),
                                            "recorded_namespace": recorded_ns or ""})


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--ros-args"]:
        log_playback_node.main()
        return 0
    args, rest = parse_args(argv, __doc__.splitlines()[0])
    try:
        if args.inputs_only:
            return inputs_only(args.mcap, rest, args.recorded_namespace)
        topics = [t.strip() for t in args.topics.split(",")] if args.topics else None
        if topics:
            contract_topics(topics)  # refuse unknown names before starting ROS
        read_log(args.mcap)          # and a file that is not a whole MCAP
        return replay(args.mcap, args.rate, args.fast, topics, args.wait, args.recorded_namespace)
    except RecordingError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
