"""Foxglove live view: a Foxglove WebSocket server on 127.0.0.1 carrying the contract topics.

One port serves both WebSocket subprotocols (ewh_control.foxglove.v1): foxglove.sdk.v1 (the
Foxglove app; foxglove-sdk's server) and foxglove.websocket.v1 (Lichtblick, the ws-protocol
libraries; the foxglove-websocket package's server), with the same channels.

Every contract topic (the closed loop's records and /clock) and the real heater's topics
(/ewh/heater, /ewh/fallback, /grid/p1) become Foxglove channels with their ros2msg schema and
CDR encoding, exactly as they are stored in a recording, so the same layout
(docs/foxglove/ewh_layout.json) shows a recording and a live run. Raw subscriptions forward the
bytes as they came off the wire: nothing is decoded here. Channels carry the topics' full names
in the node's namespace (`/heater2/ewh/power` under `-r __ns:=/heater2`), as a recording does.

The server listens on 127.0.0.1 only (parameter `port`, default 8765; 0 picks a free port, which
the node prints; the two libraries' own servers take free ports of 127.0.0.1 behind it). To watch
from another machine, tunnel the port (e.g. `ssh -L 8765:127.0.0.1:8765`).
"""

from __future__ import annotations

import foxglove
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray

from ewh_control.foxglove.v1 import DualServer
from msg_schemas import hardware
from msg_schemas.contract import CLOCK, RECORDS, QosSpec
from msg_schemas.convert import qos_profile
from msg_schemas.definitions import SCHEMA_ENCODING, definition
from msg_schemas.rosnode import declare, parameters_declared, resolved, run

HOST = "127.0.0.1"
TOPICS = {CLOCK.topic: CLOCK, **{r.topic: r for r in RECORDS + hardware.RECORDS}}
MSG_CLASSES = {"std_msgs/msg/Float64MultiArray": Float64MultiArray, "rosgraph_msgs/msg/Clock": Clock}
# A live view needs no year of history: reliable (compatible with every publisher), volatile
# for /clock, transient-local for the records so a late viewer still gets their latest values.
VIEW_QOS = QosSpec(reliable=True, transient_local=True, depth=1000)
CLOCK_VIEW_QOS = QosSpec(reliable=False, transient_local=False, depth=10)


class FoxgloveNode(Node):
    def __init__(self, **kwargs):
        super().__init__("foxglove_bridge", **kwargs)
        port = declare(self, "port", 8765, "WebSocket port on 127.0.0.1 (0: a free one)", at_least=0,
                       at_most=65535)
        parameters_declared(self)   # --help stops here: no server is started to list the parameters
        self.fox = foxglove.Context()
        names = {topic: resolved(self, topic) for topic in TOPICS}
        self.channels = {
            topic: foxglove.Channel(
                names[topic], message_encoding="cdr", context=self.fox,
                schema=foxglove.Schema(name=spec.msg_type, encoding=SCHEMA_ENCODING,
                                       data=definition(spec.msg_type).encode()))
            for topic, spec in TOPICS.items()}
        v1_channels = {topic: {"topic": names[topic], "encoding": "cdr", "schemaName": spec.msg_type,
                               "schema": definition(spec.msg_type), "schemaEncoding": SCHEMA_ENCODING}
                       for topic, spec in TOPICS.items()}
        try:   # the SDK's server on a free port, behind the router on `port`
            self.server = foxglove.start_server(name="ewh_control", host=HOST, port=0, context=self.fox)
        except Exception as err:   # the SDK raises its own error types
            raise ValueError(f"cannot start the Foxglove SDK server on {HOST}: {err}") from None
        try:
            self.live = DualServer("ewh_control", HOST, port, self.server.port, v1_channels)
        except OSError as err:
            self.server.stop()
            raise ValueError(f"parameter port: cannot serve Foxglove on {HOST}:{port}: {err}") from None
        self.subs = [self.create_subscription(
            MSG_CLASSES[spec.msg_type], topic, lambda data, t=topic: self.forward(t, data),
            qos_profile(CLOCK_VIEW_QOS if topic == CLOCK.topic else VIEW_QOS), raw=True)
            for topic, spec in TOPICS.items()]
        self.get_logger().info(f"Foxglove WebSocket server on ws://{HOST}:{self.live.port} "
                               f"(foxglove.sdk.v1 and foxglove.websocket.v1)")
        print(f"foxglove: ws://{HOST}:{self.live.port}", flush=True)

    def forward(self, topic: str, data: bytes) -> None:
        """One raw message to the clients of both subprotocols."""
        self.channels[topic].log(data)
        self.live.publish(topic, data)

    def destroy_node(self) -> None:
        self.server.stop()   # first: its clients' closing handshakes still pass the router
        self.live.stop()
        super().destroy_node()


def main(args=None) -> None:
    run(FoxgloveNode, args)


if __name__ == "__main__":
    main()
