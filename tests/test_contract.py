"""The topic contract: record round trips, schema checks, step joining, one place for names."""

import ast
import math
from pathlib import Path

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float64MultiArray

from msg_schemas import contract
from msg_schemas.contract import CLOCK, EWH_COMMAND, EWH_POWER, EWH_STATE, RECORDS, DecidedBy
from msg_schemas.convert import (
    SchemaError,
    clock_cdr,
    clock_from_cdr,
    clock_msg,
    clock_seconds,
    from_cdr,
    from_msg,
    to_cdr,
    to_msg,
)
from msg_schemas.hardware import GRID, HEATER
from msg_schemas.lockstep import StepJoin, StepTally, step_index

ROOT = Path(__file__).resolve().parents[1]


def test_record_round_trip_is_exact():
    values = {"stamp_s": 1633039200.0, "t_top_c": 55.123456789012345, "t_bottom_c": 44.9,
              "t_backup_c": 44.9, "t_mean_c": 48.2}
    assert from_msg(EWH_STATE, to_msg(EWH_STATE, values)) == values


def test_nan_fields_travel_but_stamp_must_be_finite():
    msg = to_msg(EWH_POWER, {"stamp_s": 0.0, "p_ewh_w": 0.0, "t_outlet_c": math.nan, "cutout": 0.0,
                              "u_applied": 0.0, "decided_by": 0.0})
    assert math.isnan(from_msg(EWH_POWER, msg)["t_outlet_c"])
    msg.data[0] = math.nan
    with pytest.raises(SchemaError, match="stamp_s"):
        from_msg(EWH_POWER, msg)


def test_foreign_schema_is_refused():
    msg = to_msg(EWH_POWER, {"stamp_s": 0.0, "p_ewh_w": 0.0, "t_outlet_c": 0.0, "cutout": 0.0,
                              "u_applied": 0.0, "decided_by": 0.0})
    with pytest.raises(SchemaError, match="ewh/state: expected fields"):
        from_msg(EWH_STATE, msg)
    with pytest.raises(SchemaError, match="missing field"):
        to_msg(EWH_STATE, {"stamp_s": 0.0})


def test_clock_conversion():
    assert clock_seconds(clock_msg(1633039200.25)) == 1633039200.25
    assert clock_cdr(1633039200.25) == serialize_message(clock_msg(1633039200.25))


@pytest.mark.parametrize("stamp_s", [1633039200.0, 1633039200.25, 1633039200.123456789, 0.5])
def test_a_serialized_tick_reads_as_its_message(stamp_s):
    """clock_from_cdr reads rclpy's bytes as clock_seconds reads the message, to the bit; bytes
    of another byte order (big-endian CDR) are deserialized."""
    msg = clock_msg(stamp_s)
    assert clock_from_cdr(serialize_message(msg)) == clock_seconds(msg)
    big_endian = (b"\x00\x00\x00\x00" + msg.clock.sec.to_bytes(4, "big")
                  + msg.clock.nanosec.to_bytes(4, "big"))
    assert clock_from_cdr(big_endian) == clock_seconds(msg)


@pytest.mark.parametrize("record", RECORDS + (HEATER, GRID), ids=lambda r: r.topic)
def test_serialized_records_are_rclpy_s_messages(record):
    """to_cdr is the message rclpy serializes (read back by rclpy), from_cdr reads rclpy's
    bytes (whose padding is not zeroed) as from_msg reads the message; NaN fields travel."""
    values = {f: (math.nan if i == 2 else 1633039200.0 + i / 7) for i, f in enumerate(record.fields)}
    same = lambda a, b: a.keys() == b.keys() and all(  # noqa: E731
        x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a.values(), b.values()))
    ours = to_cdr(record, values)
    assert same(from_msg(record, deserialize_message(ours, Float64MultiArray)), values)
    assert same(from_cdr(record, serialize_message(to_msg(record, values))), values)
    assert same(from_cdr(record, ours), values)


def test_serialized_records_are_checked_as_messages():
    power = {"stamp_s": 0.0, "p_ewh_w": 0.0, "t_outlet_c": 0.0, "cutout": 0.0, "u_applied": 0.0,
             "decided_by": 0.0}
    with pytest.raises(SchemaError, match=f"{EWH_STATE.topic}: expected fields"):
        from_cdr(EWH_STATE, to_cdr(EWH_POWER, power))
    with pytest.raises(SchemaError, match="stamp_s is not finite"):
        from_cdr(EWH_POWER, to_cdr(EWH_POWER, {**power, "stamp_s": math.inf}))
    short = to_msg(EWH_POWER, power)
    short.data = short.data[:3]
    with pytest.raises(SchemaError, match="expected 6 values, got 3"):
        from_cdr(EWH_POWER, serialize_message(short))
    with pytest.raises(SchemaError, match="missing field"):
        to_cdr(EWH_STATE, {"stamp_s": 0.0})


def test_step_join_releases_each_stamp_once_and_complete():
    join = StepJoin("a", "b")
    assert join.add("a", {"stamp_s": 0.0}) is None
    assert join.add("b", {"stamp_s": 900.0}) is None
    step = join.add("b", {"stamp_s": 0.0, "x": 1.0})
    assert step == {"a": {"stamp_s": 0.0}, "b": {"stamp_s": 0.0, "x": 1.0}}
    assert join.add("a", {"stamp_s": 0.0}) is None           # a resend of a released step
    assert join.add("a", {"stamp_s": 900.0}) is not None
    with pytest.raises(KeyError, match="unknown stream"):
        join.add("c", {"stamp_s": 0.0})


def test_step_index_is_the_step_a_stamp_starts_or_none():
    assert [step_index(s, 900.0, 900.0, 3) for s in (900.0, 2700.0, 3600.0, 1000.0, 0.0)] == [0, 2, None, None, None]


def test_step_tally_counts_distinct_steps_and_the_backups_steps_as_commanded():
    tally = StepTally([CLOCK.topic, EWH_COMMAND.topic, EWH_POWER.topic])
    for k in range(3):
        tally.add(CLOCK.topic, k)
        tally.add(CLOCK.topic, k)                        # a step published again counts once
        tally.add(EWH_POWER.topic, k, float(DecidedBy.BACKUP if k == 2 else DecidedBy.AGENT))
    tally.add(EWH_COMMAND.topic, 0)
    assert tally.count(EWH_COMMAND.topic) == 2 and tally.complete() == 2   # 0, and 2 the backup's
    tally.add(EWH_COMMAND.topic, 1)
    assert [tally.count(t) for t in tally.seen] == [3, 3, 3] and tally.complete() == 3


def test_topic_names_are_relative_and_resolve_in_a_namespace():
    """Relative names put a whole loop under a namespace (the clock's too: each loop has its own
    simulated time); a recorded full name splits back into namespace and contract topic."""
    from msg_schemas import hardware

    topics = [contract.CLOCK.topic, *(r.topic for r in RECORDS + hardware.RECORDS)]
    assert all(not t.startswith("/") for t in topics), topics
    assert contract.resolve("ewh/power") == "/ewh/power" and contract.resolve("clock") == "/clock"
    assert contract.resolve("ewh/power", "heater2") == "/heater2/ewh/power"
    assert contract.resolve("clock", "/site/heater2/") == "/site/heater2/clock"
    assert contract.split_name("/site/heater2/ewh/power", topics) == ("/site/heater2", "ewh/power")
    assert contract.split_name("/ewh/power", topics) == ("/", "ewh/power")
    assert contract.split_name("/heater2/ewh/other", topics) is None
    for bad in ("2heater", "heater-2", "a//b c"):
        with pytest.raises(ValueError, match="not a ROS name"):
            contract.namespace_of(bad)
    assert contract.CLOCK_REMAP[-1] == "/clock:=clock"   # rclpy's time source: the loop's clock


def test_topic_names_are_spelled_only_in_msg_schemas():
    names = {r.topic for r in RECORDS} | {contract.CLOCK.topic}
    names = {"/" + n for n in names} | names - {"clock"}   # resolved too; a bare "clock" is a word
    offenders = []
    for package in ("ewh_control", "ewh_sim", "tariff_monitor"):
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Constant) and node.value in names:
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.value}")
    assert not offenders, offenders
