"""Conversions between core values and ROS messages, and QoS profiles for the contract."""

from __future__ import annotations

import math
from collections.abc import Mapping

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from msg_schemas.contract import QosSpec, Record


class SchemaError(ValueError):
    """A message that does not match the record it was received as."""


def qos_profile(spec: QosSpec) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local
                    else DurabilityPolicy.VOLATILE),
    )


def to_msg(record: Record, values: Mapping[str, float]) -> Float64MultiArray:
    """Pack `values` (every field of `record`, by name) into a labelled Float64MultiArray."""
    missing = [f for f in record.fields if f not in values]
    if missing:
        raise SchemaError(f"{record.topic}: missing field(s) {missing}")
    msg = Float64MultiArray()
    n = len(record.fields)
    msg.layout.dim = [MultiArrayDimension(label=record.label, size=n, stride=n)]
    msg.data = [float(values[f]) for f in record.fields]
    return msg


def from_msg(record: Record, msg: Float64MultiArray) -> dict[str, float]:
    """Unpack a record, refusing another schema or a message without a finite stamp."""
    dims = msg.layout.dim
    if len(dims) != 1 or dims[0].label != record.label:
        got = dims[0].label if dims else "<no layout>"
        raise SchemaError(f"{record.topic}: expected fields '{record.label}', got '{got}'")
    if len(msg.data) != len(record.fields):
        raise SchemaError(
            f"{record.topic}: expected {len(record.fields)} values, got {len(msg.data)}")
    values = dict(zip(record.fields, (float(v) for v in msg.data)))
    if not math.isfinite(values["stamp_s"]):
        raise SchemaError(f"{record.topic}: stamp_s is not finite ({values['stamp_s']})")
    return values


def clock_msg(stamp_s: float) -> Clock:
    msg = Clock()
    sec = math.floor(stamp_s)
    msg.clock.sec = int(sec)
    msg.clock.nanosec = int(round((stamp_s - sec) * 1e9))
    return msg


def clock_seconds(msg: Clock) -> float:
    return msg.clock.sec + msg.clock.nanosec * 1e-9
