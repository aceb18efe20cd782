"""The replay's schedule without ROS (ewh_control.recording.replay_core.ReplaySchedule): recorded
pace scaled by the rate, as fast as possible in batches, skipped messages named then counted."""

import subprocess
import sys

import pytest

from ewh_control.recording.bag import RecordingError
from ewh_control.recording.bag_reader import Logged
from ewh_control.recording.replay_core import MAX_WARNINGS, ReplaySchedule
from msg_schemas.contract import EWH_POWER, HOUSEHOLD

NOBODY, SOMEONE = (lambda: False), (lambda: True)


def message(topic: str, log_s: float, problem: str | None = None) -> Logged:
    return Logged(topic, int(log_s * 1e9), int(log_s * 1e9), None if problem else {"stamp_s": log_s}, problem)


def published(actions) -> list[float]:
    return [m.log_time_ns / 1e9 for kind, m in actions if kind == "publish"]


def test_messages_come_at_their_recorded_times_scaled_by_the_rate_once_someone_listens():
    log = [message(HOUSEHOLD.topic, 10.0), message(EWH_POWER.topic, 11.0), message(HOUSEHOLD.topic, 13.0)]
    schedule = ReplaySchedule(iter(log), mono_s=100.0, rate=2.0, wait_s=5.0)
    assert schedule.due(101.0, NOBODY) == []               # nobody listens yet
    assert published(schedule.due(102.0, SOMEONE)) == [10.0]   # starts: the first at once
    assert published(schedule.due(102.4, SOMEONE)) == []
    assert published(schedule.due(102.5, SOMEONE)) == [11.0]   # 1 s recorded at rate 2
    assert not schedule.finished
    assert published(schedule.due(103.6, SOMEONE)) == [13.0] and schedule.finished   # the last
    assert schedule.due(103.7, SOMEONE) == []


def test_without_a_listener_the_replay_starts_after_wait_s():
    schedule = ReplaySchedule(iter([message(HOUSEHOLD.topic, 0.0)]), mono_s=0.0, wait_s=5.0)
    asked = []
    assert schedule.due(4.9, lambda: asked.append(1) or False) == [] and asked
    assert published(schedule.due(5.0, NOBODY)) == [0.0]


def test_fast_replay_keeps_the_recorded_order_in_batches():
    log = [message(HOUSEHOLD.topic, 900.0 * k) for k in range(5)]
    schedule = ReplaySchedule(iter(log), mono_s=0.0, fast=True, batch=2)
    batches = [published(schedule.due(0.0, SOMEONE)) for _ in range(3)]
    assert batches == [[0.0, 900.0], [1800.0, 2700.0], [3600.0]] and schedule.finished


def test_unusable_messages_are_skipped_named_then_only_counted():
    log = [message(HOUSEHOLD.topic, k, "fields 'x', expected 'y'") for k in range(MAX_WARNINGS + 3)]
    log.append(message(EWH_POWER.topic, 100.0))
    schedule = ReplaySchedule(iter(log), mono_s=0.0, fast=True)
    actions = schedule.due(0.0, SOMEONE)
    warnings = [text for kind, text in actions if kind == "warning"]
    assert len(warnings) == MAX_WARNINGS
    assert warnings[0] == f"skipping {HOUSEHOLD.topic} at log time 0 ns: fields 'x', expected 'y'"
    [m] = [m for kind, m in actions if kind == "publish"]
    schedule.sent(m.topic)
    assert schedule.skipped == {HOUSEHOLD.topic: MAX_WARNINGS + 3}
    assert schedule.report() == (f"replayed 1 messages: {EWH_POWER.topic} 1; "
                                 f"skipped {MAX_WARNINGS + 3}: {HOUSEHOLD.topic} {MAX_WARNINGS + 3}")


def test_a_recording_that_breaks_off_ends_the_replay_with_its_error():
    def broken():
        yield message(HOUSEHOLD.topic, 0.0)
        raise RecordingError("run.mcap: corrupted MCAP file (chunk CRC)")

    schedule = ReplaySchedule(broken(), mono_s=0.0, fast=True)
    assert published(schedule.due(0.0, SOMEONE)) == [0.0]
    assert schedule.finished and schedule.error == "run.mcap: corrupted MCAP file (chunk CRC)"
    with pytest.raises(ValueError, match="rate must be > 0"):
        ReplaySchedule(iter([]), mono_s=0.0, rate=0.0)


def test_records_of_an_older_recording_are_replayed_and_said_once_to_lack_fields():
    note = f"{EWH_POWER.topic}: recorded before 2026-12-15, without u_applied, decided_by (read as unknown, NaN)"
    log = [Logged(EWH_POWER.topic, k, k, {"stamp_s": float(k)}, note=note) for k in range(3)]
    actions = ReplaySchedule(iter(log), mono_s=0.0, fast=True).due(0.0, SOMEONE)
    assert [text for kind, text in actions if kind == "warning"] == [f"{note}; replayed so"]
    assert len(published(actions)) == 3


def test_it_imports_no_rclpy():
    code = "import sys, ewh_control.recording.replay_core; print('rclpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
