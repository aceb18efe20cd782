"""Conversions between core values and ROS messages, and QoS profiles for the contract."""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from functools import lru_cache
from typing import NamedTuple

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from msg_schemas.contract import QosSpec, Record

_CDR_LE = b"\x00\x01\x00\x00"  # encapsulation header: plain CDR, little endian
_CLOCK_CDR = struct.Struct("<iI")  # a Clock's sec, nanosec after the header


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


class _CdrLayout(NamedTuple):
    head: bytes  # the serialized message up to its values (padding zero)
    label_end: int  # head[:label_end]: header, one dimension, its label: what a reader compares
    count_at: int  # offset of the values' count
    values: struct.Struct  # the values, at len(head)


@lru_cache(maxsize=None)
def _cdr_layout(record: Record) -> _CdrLayout:
    """A record's Float64MultiArray in XCDR1 little endian (what Fast DDS carries), alignment
    counted from the end of the 4-byte encapsulation header."""
    label = record.label.encode() + b"\0"
    n = len(record.fields)
    head = _CDR_LE + struct.pack("<II", 1, len(label)) + label
    label_end = len(head)
    head += b"\0" * (-(len(head) - 4) % 4) + struct.pack("<III", n, n, 0)  # size, stride, offset
    count_at = len(head)
    head += struct.pack("<I", n)
    head += b"\0" * (-(len(head) - 4) % 8)
    return _CdrLayout(head, label_end, count_at, struct.Struct(f"<{n}d"))


def to_cdr(record: Record, values: Mapping[str, float]) -> bytes:
    """to_msg's message as the bytes DDS carries, without building it: publish() of bytes skips
    the Python message and its conversion, most of a publish's Python cost on every step."""
    layout = _cdr_layout(record)
    try:
        return layout.head + layout.values.pack(*[values[f] for f in record.fields])
    except (KeyError, struct.error):
        return serialize_message(to_msg(record, values))  # or to_msg's error


def from_cdr(record: Record, data: bytes) -> dict[str, float]:
    """from_msg of a serialized record, read in place when it has to_cdr's layout (padding
    aside); any other (another byte order or schema) is deserialized and checked by from_msg."""
    layout = _cdr_layout(record)
    if (len(data) == len(layout.head) + layout.values.size
            and data[:layout.label_end] == layout.head[:layout.label_end]
            and data[layout.count_at:layout.count_at + 4] == layout.head[layout.count_at:layout.count_at + 4]):
        values = dict(zip(record.fields, layout.values.unpack_from(data, len(layout.head))))
        if not math.isfinite(values["stamp_s"]):
            raise SchemaError(f"{record.topic}: stamp_s is not finite ({values['stamp_s']})")
        return values
    return from_msg(record, deserialize_message(data, Float64MultiArray))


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


def clock_cdr(stamp_s: float) -> bytes:
    """clock_msg(stamp_s) as the bytes DDS carries (see to_cdr)."""
    sec = math.floor(stamp_s)
    return _CDR_LE + _CLOCK_CDR.pack(int(sec), int(round((stamp_s - sec) * 1e9)))


def clock_seconds(msg: Clock) -> float:
    return msg.clock.sec + msg.clock.nanosec * 1e-9


def clock_from_cdr(data: bytes) -> float:
    """clock_seconds of a serialized Clock, read in place when it has clock_cdr's layout; any
    other (another byte order) is deserialized."""
    if len(data) == 4 + _CLOCK_CDR.size and data[:4] == _CDR_LE:
        sec, nanosec = _CLOCK_CDR.unpack_from(data, 4)
        return sec + nanosec * 1e-9
    return clock_seconds(deserialize_message(data, Clock))
