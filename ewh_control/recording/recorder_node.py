"""Recorder node: writes every contract topic (or the `topics` subset) to a rosbag2-style MCAP.

Raw subscriptions hand over the CDR bytes as they came off the wire, so recording costs no
decoding. The recorder is off the loop's critical path: it takes what has arrived in batches
(rosnode.PolledRecords) instead of waking for each message, and logs each at the time DDS
received it. Every topic, /clock included, is subscribed with the contract's QoS: reliable and
transient-local as deep as its publisher, so a late or slow recorder (reniced, on a busy machine)
loses nothing; it is waited for, not hurried.

With `stop_after_steps` > 0 the node ends by itself once it holds that many distinct steps (stamps)
of every topic it records, /clock's ticks included, /ewh/command's but for the steps the plant's
backup decided (their /ewh/power says so; a gone agent sends none) (the launcher's runs); otherwise on
SIGINT/SIGTERM. Either way the file is finished (summary, footer), metadata.yaml is written, and
the counts are printed. Topics are resolved in the node's namespace and recorded under their
full names (`/heater2/ewh/power`), so a recording says which loop it holds.
"""

from __future__ import annotations

import sys
from pathlib import Path

from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray

from ewh_control.recording.bag import (
    CHUNK_SIZE,
    McapRecorder,
    RecordingError,
    contract_qos_dict,
    contract_topics,
    qos_dict,
)
from msg_schemas.contract import EWH_POWER
from msg_schemas.convert import SchemaError, from_cdr
from msg_schemas.lockstep import StepTally
from msg_schemas.rosnode import RECORDER_NODE, PolledRecords, declare, parameters_declared, resolved, run

MSG_CLASSES = {"std_msgs/msg/Float64MultiArray": Float64MultiArray, "rosgraph_msgs/msg/Clock": Clock}


def offered_qos(node: Node, topic: str) -> list[dict]:
    """The QoS every current publisher of `topic` offers, as rosbag2 writes it."""
    out = []
    for info in node.get_publishers_info_by_topic(topic):
        q = info.qos_profile
        out.append(qos_dict(q.history.name.lower(), q.depth, q.reliability.name.lower(),
                            q.durability.name.lower(), q.deadline.nanoseconds, q.lifespan.nanoseconds,
                            q.liveliness.name.lower(), q.liveliness_lease_duration.nanoseconds))
    return out


class RecorderNode(Node):
    def __init__(self, **kwargs):
        super().__init__(RECORDER_NODE, **kwargs)
        output = declare(self, "output", "recording_0.mcap", "MCAP file to write")
        names = [t.strip() for t in declare(self, "topics", "", "comma-separated contract topics, "
                                            "e.g. ewh/power,clock (empty: all)").split(",") if t.strip()]
        self.stop_after_steps = declare(self, "stop_after_steps", 0,
                                        "stop once every record topic has this many steps (0: never)",
                                        at_least=0)
        chunk_size = declare(self, "chunk_size", CHUNK_SIZE, "MCAP chunk size (bytes)", at_least=1024)
        parameters_declared(self)
        try:
            topics = contract_topics(names or None)
        except RecordingError as err:
            raise ValueError(f"parameter topics: {err}") from None
        try:
            self.recording = McapRecorder(Path(output), chunk_size=chunk_size)
        except RecordingError as err:
            raise ValueError(f"parameter output: {err}") from None
        self.failure: str | None = None  # why the recording stopped early (a full disk)
        self.tally = StepTally(topics)   # stamps [ns] per topic
        self.steps = self.tally.seen
        self.full = {t: resolved(self, t) for t in topics}  # the names in the recording
        self.complete = False
        self.records = PolledRecords(self)
        # power last: the plant starts once it counts enough power subscribers, by then the rest is up
        for topic in sorted(topics, key=lambda t: t == EWH_POWER.topic):
            spec = topics[topic]
            self.recording.declare(self.full[topic], spec.msg_type, [contract_qos_dict(spec.qos)])
            self.records.add_raw(topic, MSG_CLASSES[spec.msg_type], spec.qos,
                                 lambda data, received_ns, t=topic: self.on_message(t, data, received_ns))

    def on_message(self, topic: str, data: bytes, received_ns: int) -> None:
        if self.failure or self.recording.closed:  # stopped early, or a callback racing the shutdown
            return
        log = self.recording.topics[self.full[topic]]
        try:
            stamp = self.recording.add(self.full[topic], data, received_ns,
                                       offered_qos(self, topic) if log.count == 0 else None)
        except RecordingError as err:  # closed at its last complete chunk; the node stops
            self._fail(err)
            return
        if stamp is None:
            return
        self.tally.add(topic, stamp, self.decided_by(data) if topic == EWH_POWER.topic else None)
        if self.stop_after_steps > 0 and self.tally.complete() >= self.stop_after_steps:
            self.complete = True

    def recorded(self, topic: str) -> int:
        """Steps of `topic` recorded; for /ewh/command, the backup's steps count as done."""
        return self.tally.count(topic)

    @staticmethod
    def decided_by(data: bytes) -> float | None:
        try:
            return from_cdr(EWH_POWER, data)["decided_by"]
        except SchemaError:
            return None

    def destroy_node(self) -> None:
        """Finish the recording before the node goes, and say what it holds (once)."""
        if not self.recording.closed:
            self.records.drain()
            try:
                self.recording.close()
            except RecordingError as err:
                self._fail(err)
            counts = self.recording.counts()
            print(f"recorder: {sum(counts.values())} messages received into {self.recording.path}: "
                  + ", ".join(f"{t} {n}" for t, n in counts.items()), flush=True)
        self.records.destroy()
        super().destroy_node()

    def _fail(self, err: RecordingError) -> None:
        self.failure = str(err)
        self.get_logger().error(self.failure)


def main(args=None) -> None:
    """Spin until SIGINT/SIGTERM or, with stop_after_steps, until the run is all recorded; exit
    status 1 if the recording could not be written to the end."""
    nodes = []
    run(lambda: nodes.append(RecorderNode()) or nodes[-1], args,
        done=lambda node: node.complete or node.failure is not None)
    if nodes and nodes[0].failure:
        sys.exit(1)


if __name__ == "__main__":
    main()
