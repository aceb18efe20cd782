"""What every node of the stack shares: contract endpoints, parameters from dataclasses, main().

Nodes stay thin: they declare their parameters from the core's own dataclasses (so the defaults
and validation live once, in the core), create their endpoints from the contract, and hand
each message to one core call.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray

from msg_schemas.contract import CLOCK, Record
from msg_schemas.convert import SchemaError, from_msg, qos_profile


def record_publisher(node: Node, record: Record):
    return node.create_publisher(Float64MultiArray, record.topic, qos_profile(record.qos))


def record_subscription(node: Node, record: Record, callback: Callable[[dict], None]):
    """Subscribe to a record; `callback` gets its values, a foreign message is logged and dropped."""

    def receive(msg: Float64MultiArray) -> None:
        try:
            values = from_msg(record, msg)
        except SchemaError as err:
            node.get_logger().error(str(err))
            return
        callback(values)

    return node.create_subscription(Float64MultiArray, record.topic, receive, qos_profile(record.qos))


def clock_publisher(node: Node):
    return node.create_publisher(Clock, CLOCK.topic, qos_profile(CLOCK.qos))


def clock_subscription(node: Node, callback: Callable[[Clock], None]):
    return node.create_subscription(Clock, CLOCK.topic, callback, qos_profile(CLOCK.qos))


def declare(node: Node, name: str, default):
    """Declare one parameter and return its value, converted to the type of `default`.

    Dynamic typing lets a user write `-p volume_l:=200` for a float parameter.
    """
    value = node.declare_parameter(name, default, ParameterDescriptor(dynamic_typing=True)).value
    kind = type(default)
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ValueError(f"parameter {name} must be of type {kind.__name__}, got {value!r}")
    return value


def dataclass_from_params(node: Node, cls, prefix: str = "", **fixed):
    """Build the core dataclass `cls` from ROS parameters named `prefix + field`, defaults from cls.

    Validation is the dataclass's own; its ValueError names the parameter.
    """
    values = dict(fixed)
    for f in dataclasses.fields(cls):
        if f.name in fixed or f.default is dataclasses.MISSING:
            continue
        values[f.name] = declare(node, prefix + f.name, f.default)
    return cls(**values)


def run(node_factory: Callable[[], Node], args=None,
        done: Callable[[Node], bool] = lambda node: False) -> Node:
    """Spin one node until SIGINT/SIGTERM (or until `done(node)`), then return it (destroyed), so
    main() can turn its end state into an exit status; a bad parameter or an unusable file exits
    with status 2 and its message."""
    rclpy.init(args=args)
    try:
        node = node_factory()
    except (ValueError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        rclpy.try_shutdown()
        sys.exit(2)
    executor = EventsExecutor()
    executor.add_node(node)
    try:
        # EventsExecutor.spin() neither yields to SIGINT nor sleeps; spin_once does both.
        while rclpy.ok() and not done(node):
            executor.spin_once(timeout_sec=0.2)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return node
