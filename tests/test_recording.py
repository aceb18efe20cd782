"""Recording runs to MCAP: rosbag2 metadata, offline analysis, replay, crash recovery, bad files.

One simulated week is recorded by the launcher (separate processes) and shared by the tests that
only read it. CDR is compared decoded, never byte for byte (rclpy leaves junk in padding).
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader

from ewh_control.recording import analyze as analyze_cli
from ewh_control.recording.analyze import analyze
from ewh_control.recording.bag import CHUNK_SIZE, McapRecorder, RecordingError, contract_qos_dict, stamp_ns
from ewh_control.recording.bag_reader import read_log
from ewh_control.recording.recover import recover
from msg_schemas.contract import CLOCK, EWH_POWER, HOUSEHOLD, RECORDS, TARIFF, resolve
from msg_schemas.definitions import DEFINITIONS, SEPARATOR

ROOT = Path(__file__).resolve().parents[1]
WEEK_STEPS = 7 * 96
MAGIC = b"\x89MCAP0\r\n"
_week = {}


@pytest.fixture
def recorded_week(ros_domain, tmp_path_factory):
    """(run folder, summary) of a recorded week; recorded once, on the first test's domain."""
    if not _week:
        runs = tmp_path_factory.mktemp("runs")
        out = subprocess.run([sys.executable, "-m", "ewh_control.launch.single", "--days", "7",
                              "--runs-dir", str(runs), "--domain-id", str(ros_domain)],
                             capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert out.returncode == 0, out.stdout + out.stderr
        assert "recording complete" in out.stdout and "recorder: " in out.stdout
        (folder,) = runs.iterdir()
        _week.update(folder=folder, summary=json.loads((folder / "summary.json").read_text()))
    return _week["folder"], _week["summary"]


def mcap_of(folder: Path) -> Path:
    (path,) = folder.glob("*.mcap")
    return path


def test_definitions_are_the_installed_msg_files_concatenated():
    share = Path(sys.prefix) / "share"
    files = {"std_msgs/msg/Float64MultiArray": ["std_msgs/msg/Float64MultiArray",
                                                "std_msgs/msg/MultiArrayLayout",
                                                "std_msgs/msg/MultiArrayDimension"],
             "rosgraph_msgs/msg/Clock": ["rosgraph_msgs/msg/Clock", "builtin_interfaces/msg/Time"]}
    assert set(DEFINITIONS) == {r.msg_type for r in RECORDS} | {CLOCK.msg_type}
    for msg_type, parts in files.items():
        texts = [(share / f"{p}.msg").read_text() for p in parts]
        deps = [f"{SEPARATOR}MSG: {p.replace('/msg/', '/')}\n{t}" for p, t in zip(parts[1:], texts[1:])]
        assert DEFINITIONS[msg_type] == texts[0] + "".join(deps)


def test_stamp_is_read_from_raw_cdr():
    from rclpy.serialization import serialize_message

    from msg_schemas.convert import clock_msg, to_msg

    values = {"stamp_s": 1633039200.0, "pv_w": 1.0, "load_w": 2.0, "draw_l": 3.0, "f_e": 0.5, "f_p_w": 4000.0}
    assert stamp_ns(HOUSEHOLD.msg_type, serialize_message(to_msg(HOUSEHOLD, values))) == 1633039200 * 10**9
    assert stamp_ns(CLOCK.msg_type, serialize_message(clock_msg(1633039200.25))) == 1633039200_250_000_000
    assert stamp_ns(HOUSEHOLD.msg_type, b"\x00\x01") is None


def test_recorded_week_has_rosbag2_metadata_and_a_whole_mcap(recorded_week):
    folder, summary = recorded_week
    info = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["storage_identifier"] == "mcap" and info["version"] == 9
    assert info["relative_file_paths"] == [mcap_of(folder).name]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert set(counts) == {resolve(r.topic) for r in RECORDS} | {resolve(CLOCK.topic)}  # full names
    assert counts[resolve(EWH_POWER.topic)] == counts[resolve(TARIFF.topic)] == WEEK_STEPS  # no resends
    assert all(n >= WEEK_STEPS for n in counts.values())  # more when the plant asked again
    assert info["message_count"] == sum(counts.values())
    for t in info["topics_with_message_count"]:
        meta = t["topic_metadata"]
        assert meta["serialization_format"] == "cdr" and meta["offered_qos_profiles"][0]["reliability"] == "reliable"
    data = mcap_of(folder).read_bytes()
    assert data[:8] == MAGIC and data[-8:] == MAGIC
    with open(mcap_of(folder), "rb") as f:
        reader = make_reader(f)
        s = reader.get_summary()
        assert {s.channels[c].topic: n for c, n in s.statistics.channel_message_counts.items()} == counts
        assert {(x.name, x.encoding) for x in s.schemas.values()} == {
            (name, "ros2msg") for name in DEFINITIONS}
        assert all(x.data.decode() == DEFINITIONS[x.name] for x in s.schemas.values())
        assert all(c.message_encoding == "cdr" for c in s.channels.values())
    # publish_time is the simulated time the message is about
    for m in read_log(mcap_of(folder)):
        stamp = m.value if m.topic == CLOCK.topic else m.value["stamp_s"]
        assert m.problem is None and m.publish_time_ns == round(stamp * 1e9)


def test_analysis_of_the_mcap_reproduces_the_live_bill_exactly(recorded_week, tmp_path, capsys):
    folder, live = recorded_week
    summary, warnings, _ = analyze(mcap_of(folder))
    assert warnings == []
    assert summary["bill_eur"]["total_eur"] == live["tariff_monitor"]["bill_eur"]
    assert summary["mmp_kw"] == live["tariff_monitor"]["mmp_kw"]
    assert json.loads(json.dumps(summary["monthly_peaks_kw"])) == live["monthly_peaks_kw"]
    assert summary["self_consumption_ratio"] == live["self_consumption_ratio"]
    png = tmp_path / "week.png"
    assert analyze_cli.main([str(mcap_of(folder)), "--plot", "2021-10-02", "2021-10-04",
                             "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "plotted 192 steps" in capsys.readouterr().out


def test_replaying_the_log_into_a_tariff_monitor_reproduces_the_bill(recorded_week):
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node

    from ewh_control.launch.replay import ReplayNode
    from msg_schemas.rosnode import record_subscription
    from tariff_monitor.monitor_node import TariffMonitorNode

    folder, live = recorded_week
    rclpy.init()
    try:
        monitor, probe = TariffMonitorNode(), Node("probe")
        bills = []
        probe.sub = record_subscription(probe, TARIFF, bills.append)
        replay = ReplayNode(mcap_of(folder), fast=True, topics=[HOUSEHOLD.topic, EWH_POWER.topic])
        executor = EventsExecutor()
        for node in (monitor, probe, replay):
            executor.add_node(node)
        deadline = time.monotonic() + 60
        while (not replay.done or len(bills) < WEEK_STEPS) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert replay.schedule.skipped == {} and len(bills) == WEEK_STEPS
        assert bills[-1]["bill_eur"] == live["tariff_monitor"]["bill_eur"]
    finally:
        for node in (monitor, probe, replay):
            node.destroy_node()
        rclpy.try_shutdown()


def test_inputs_only_replay_drives_the_loop_to_the_same_run(recorded_week, tmp_path):
    folder, live = recorded_week
    out = subprocess.run([sys.executable, "-m", "ewh_control.launch.replay", str(mcap_of(folder)),
                          "--inputs-only", "--one-process", "--runs-dir", str(tmp_path),
                          "--domain-id", os.environ["ROS_DOMAIN_ID"]],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    (run,) = tmp_path.iterdir()
    again = json.loads((run / "summary.json").read_text())
    assert again["tariff_monitor"] == live["tariff_monitor"] and again["ewh_kwh"] == live["ewh_kwh"]


_days = {}


def recorded_day(namespace: str, domain: int, tmp_path_factory) -> tuple[Path, dict]:
    """(recording, summary) of one recorded day of hc in `namespace`, separate processes;
    recorded once per namespace."""
    if namespace not in _days:
        runs = tmp_path_factory.mktemp("day")
        out = subprocess.run([sys.executable, "-m", "ewh_control.launch.single", "--days", "1", "--controller", "hc",
                              "--namespace", namespace, "--runs-dir", str(runs), "--domain-id", str(domain),
                              "--no-progress"], capture_output=True, text=True, timeout=300, cwd=ROOT)
        assert out.returncode == 0, out.stdout + out.stderr
        (folder,) = runs.iterdir()
        _days[namespace] = mcap_of(folder), json.loads((folder / "summary.json").read_text())
    return _days[namespace]


@pytest.mark.parametrize("namespace", ["/", "heater1"])
def test_inputs_only_replay_in_separate_processes_as_the_docs_write_it(ros_domain, dds_shm_cleanup,
                                                                       tmp_path_factory, namespace):
    """`replay RUN.mcap --inputs-only --controller hc` (docs/recording.md), every node its own
    process, of a root and of a namespaced recording: the run the recording holds, again."""
    mcap, live = recorded_day(namespace, ros_domain, tmp_path_factory)
    runs = tmp_path_factory.mktemp("replays")
    out = subprocess.run([sys.executable, "-m", "ewh_control.launch.replay", str(mcap), "--inputs-only",
                          "--controller", "hc", "--runs-dir", str(runs), "--domain-id", str(ros_domain),
                          "--no-progress"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0 and "Traceback" not in out.stderr, out.stdout + out.stderr
    (run,) = runs.iterdir()
    again = json.loads((run / "summary.json").read_text())
    assert again["tariff_monitor"] == live["tariff_monitor"] and again["ewh_kwh"] == live["ewh_kwh"]
    assert again["steps"] == live["steps"] == 96


def test_a_replay_that_fails_to_start_leaves_no_run_folder(ros_domain, dds_shm_cleanup, tmp_path_factory):
    """A node that cannot start (the Foxglove port is taken) fails the replay before a step ran:
    its error shows, no traceback, and no empty run folder is left behind."""
    import socket

    mcap, _ = recorded_day("/", ros_domain, tmp_path_factory)
    runs = tmp_path_factory.mktemp("failed")
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        out = subprocess.run([sys.executable, "-m", "ewh_control.launch.replay", str(mcap), "--inputs-only",
                              "--controller", "hc", "--runs-dir", str(runs), "--domain-id", str(ros_domain),
                              "--no-progress", "--foxglove", str(port)],
                             capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 1, out.stdout + out.stderr
    assert f"cannot serve Foxglove on 127.0.0.1:{port}" in out.stderr and "Traceback" not in out.stderr, out.stderr
    assert list(runs.iterdir()) == [] and "nothing was recorded" in out.stderr, out.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_recorder_finishes_on_signals_and_a_killed_file_is_recovered(ros_domain, dds_shm_cleanup, tmp_path, sig):
    """SIGINT/SIGTERM: a whole file with every message; SIGKILL: recovered, at most a chunk lost."""
    import rclpy
    from rclpy.duration import Duration
    from rclpy.node import Node
    from rclpy.serialization import serialize_message

    from msg_schemas.convert import to_msg
    from msg_schemas.rosnode import record_publisher

    n, path = 3000, tmp_path / "bag" / "bag_0.mcap"
    record = 31 + len(serialize_message(to_msg(HOUSEHOLD, {name: 0.0 for name in HOUSEHOLD.fields})))
    per_chunk = CHUNK_SIZE // record + 1   # Message records a chunk holds, at most

    def saved_so_far() -> int:
        """Messages in the complete chunks of the file being written."""
        try:
            counts, _ = recover(path, tmp_path / "probe" / "probe_0.mcap")
        except RecordingError:  # not even the header yet
            return 0
        return sum(counts.values())

    rclpy.init()
    node = Node("flood")
    pub = record_publisher(node, HOUSEHOLD)
    proc = subprocess.Popen([sys.executable, "-m", "ewh_control.recording.recorder_node", "--ros-args",
                             "-p", f"output:={path}", "-p", f"topics:={HOUSEHOLD.topic}"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        sent = [{"stamp_s": 1.6e9 + 900.0 * k, "pv_w": k * 0.5, "load_w": 300.0 + k, "draw_l": k % 7, "f_e": 0.5,
                 "f_p_w": 4000.0}
                for k in range(n)]
        for values in sent:
            pub.publish(to_msg(HOUSEHOLD, values))
        assert pub.wait_for_all_acked(Duration(seconds=20))
        written_by = time.monotonic() + 60  # a guard against a hang, not a time the test expects
        while saved_so_far() < n - per_chunk:  # the recorder has written all but its open chunk
            assert time.monotonic() < written_by, f"{saved_so_far()} of {n} messages in whole chunks"
            time.sleep(0.1)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        node.destroy_node()
        rclpy.try_shutdown()
    if sig != signal.SIGKILL:
        assert proc.returncode == 0 and "Traceback" not in err, err
        assert f"{HOUSEHOLD.topic} {n}" in out
        info = yaml.safe_load((path.parent / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert info["message_count"] == n
        got = [m.value for m in read_log(path)]
        assert got == sent
        return
    with pytest.raises(RecordingError, match="truncated.*recover"):
        read_log(path)
    saved = tmp_path / "saved" / "saved_0.mcap"
    out = subprocess.run([sys.executable, "-m", "ewh_control.recording.recover", str(path), str(saved)],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    got = [m.value for m in read_log(saved)]
    assert f"recovered {len(got)} messages" in out.stdout
    assert n - per_chunk <= len(got) <= n, (len(got), per_chunk)
    assert got == sent[:len(got)]
    assert yaml.safe_load((saved.parent / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]["message_count"] == len(got)


def _killed_recording(path: Path, n: int = 400) -> bytes:
    """The bytes a SIGKILLed recorder leaves: complete chunks, the open one cut, no summary."""
    from rclpy.serialization import serialize_message

    from msg_schemas.convert import to_msg

    rec = McapRecorder(path, chunk_size=4096)
    rec.declare(HOUSEHOLD.topic, HOUSEHOLD.msg_type, [contract_qos_dict(HOUSEHOLD.qos)])
    for k in range(n):
        rec.add(HOUSEHOLD.topic, serialize_message(to_msg(HOUSEHOLD, {
            "stamp_s": 1.6e9 + 900.0 * k, "pv_w": 0.0, "load_w": 300.0 + k, "draw_l": 0.0,
            "f_e": 0.5, "f_p_w": 0.0})), k)
    os.close(rec._stream.fd)  # as SIGKILL leaves it: the chunks written out, no end
    path.with_name(f".{path.name}.reserve").unlink()
    return path.read_bytes()


@pytest.mark.parametrize("alias", ["hard link", "symlink", "other path"])
def test_recover_refuses_an_output_that_is_the_input_under_another_name(tmp_path, alias):
    broken = tmp_path / "run" / "broken_0.mcap"
    broken.parent.mkdir()
    data = _killed_recording(broken)
    out = tmp_path / "out_0.mcap"
    if alias == "hard link":
        os.link(broken, out)
    elif alias == "symlink":
        out.symlink_to(broken)
    else:
        out = tmp_path / "run" / ".." / "run" / "." / "broken_0.mcap"
    got = subprocess.run([sys.executable, "-m", "ewh_control.recording.recover", str(broken), str(out)],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert got.returncode == 1 and "Traceback" not in got.stderr, got.stderr
    assert f"{out}: is the same file as {broken}" in got.stderr
    assert broken.read_bytes() == data
    assert sorted(p.name for p in broken.parent.iterdir()) == ["broken_0.mcap"]


def test_recover_writes_the_output_whole_or_not_at_all(tmp_path):
    broken = tmp_path / "broken_0.mcap"
    data = _killed_recording(broken)
    out = tmp_path / "saved" / "saved_0.mcap"
    out.parent.mkdir()
    out.write_bytes(b"an older file of the same name")
    counts, stopped = recover(broken, out)
    assert stopped and 0 < counts[HOUSEHOLD.topic] < 400
    assert [m.value["load_w"] for m in read_log(out)] == [300.0 + k for k in range(counts[HOUSEHOLD.topic])]
    assert sorted(p.name for p in out.parent.iterdir()) == ["metadata.yaml", "saved_0.mcap"]
    assert broken.read_bytes() == data
    with pytest.raises(RecordingError, match=f"{tmp_path / 'file' / 'x_0.mcap'}: cannot write"):
        (tmp_path / "file").write_text("a file where a folder should be")
        recover(broken, tmp_path / "file" / "x_0.mcap")


def test_a_valid_mcap_of_another_schema_names_what_it_holds_and_what_was_expected(tmp_path, capsys):
    from mcap.writer import Writer

    path = tmp_path / "other.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema("acme.Telemetry", "jsonschema", b"{}")
        channel = w.register_channel("/telemetry", "json", schema)
        for k in range(3):
            w.add_message(channel, log_time=k, publish_time=k, data=b"{}")
        w.finish()
    assert analyze_cli.main([str(path)]) == 1
    err = capsys.readouterr().err
    assert f"{path}: nothing to meter" in err
    assert "found: /telemetry (acme.Telemetry, 3 messages)" in err
    assert (f"expected: {HOUSEHOLD.topic} ({HOUSEHOLD.msg_type} with fields '{HOUSEHOLD.label}'); "
            f"{EWH_POWER.topic} ({EWH_POWER.msg_type} with fields '{EWH_POWER.label}')") in err
    from ewh_control.recording.replay_core import household_inputs
    with pytest.raises(RecordingError, match=f"no usable {HOUSEHOLD.topic}.*found: /telemetry"):
        household_inputs(path)


def test_a_recording_from_before_power_said_who_decided_is_analysed_with_that_unknown(tmp_path, capsys):
    """/ewh/power without u_applied and decided_by (before 2026-12-15), /household/inputs without
    the forecast features (before 2026-12-14): the bill as from a current recording, a note
    naming the missing fields, and the backup's steps unknown, not 0."""
    from dataclasses import replace

    from rclpy.serialization import serialize_message

    from msg_schemas.contract import EWH_COMMAND, EWH_STATE
    from msg_schemas.convert import to_msg
    from tariff_monitor.tariff import TariffMeter, TariffParams

    old_power = replace(EWH_POWER, fields=("stamp_s", "p_ewh_w", "t_outlet_c", "cutout"))
    old_inputs = replace(HOUSEHOLD, fields=("stamp_s", "pv_w", "load_w", "draw_l"))
    path = tmp_path / "old_0.mcap"
    rec = McapRecorder(path)
    for record in (old_inputs, EWH_STATE, EWH_COMMAND, old_power):
        rec.declare(record.topic, record.msg_type, [contract_qos_dict(record.qos)])
    meter = TariffMeter(TariffParams(), step_s=900.0)
    for k in range(8):
        stamp, p_ewh_w, load_w, pv_w = 1633039200.0 + 900.0 * k, 2400.0 * (k % 2), 300.0 + 10 * k, 500.0 * (k > 3)
        meter.add(stamp, p_ewh_w, load_w, pv_w)
        for record, values in ((old_inputs, {"pv_w": pv_w, "load_w": load_w, "draw_l": 5.0}),
                               (EWH_STATE, {"t_top_c": 52.0, "t_bottom_c": 48.0, "t_backup_c": 50.0, "t_mean_c": 50.0}),
                               (EWH_COMMAND, {"u": k % 2, "u_policy": k % 2, "fallback": 0.0}),
                               (old_power, {"p_ewh_w": p_ewh_w, "t_outlet_c": 50.0, "cutout": 0.0})):
            rec.add(record.topic, serialize_message(to_msg(record, {"stamp_s": stamp, **values})), 10 * k)
    rec.close()
    summary, warnings, log = analyze(path)
    assert warnings == [] and summary["metered_steps"] == 8
    assert summary["bill_eur"]["total_eur"] == meter.bill().total_eur and summary["mmp_kw"] == meter.mmp_kw
    assert summary["backup_steps"] is None and summary["asked_again_steps"] is None
    assert log.notes == {
        EWH_POWER.topic: f"{EWH_POWER.topic}: recorded before 2026-12-15, without u_applied, decided_by "
                         "(read as unknown, NaN)",
        HOUSEHOLD.topic: f"{HOUSEHOLD.topic}: recorded before 2026-12-14, without f_e, f_p_w (read as unknown, NaN)"}
    assert analyze_cli.main([str(path)]) == 0
    out, err = capsys.readouterr()
    assert f"NOTE: {log.notes[EWH_POWER.topic]}" in err and "WARNING" not in err
    assert "lockstep: not recorded who decided each step (/ewh/power without decided_by)" in out
    newer = tmp_path / "other_0.mcap"          # a field list that never was is still refused
    rec = McapRecorder(newer)
    rec.declare(EWH_POWER.topic, EWH_POWER.msg_type, [])
    rec.add(EWH_POWER.topic, serialize_message(to_msg(replace(EWH_POWER, fields=("stamp_s", "p_ewh_w")),
                                                      {"stamp_s": 0.0, "p_ewh_w": 1.0})), 0)
    rec.close()
    [m] = read_log(newer)
    assert m.problem == f"fields 'stamp_s,p_ewh_w', expected '{EWH_POWER.label}'"


def test_a_foreign_type_on_a_contract_topic_is_named(tmp_path, capsys):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from msg_schemas.convert import to_msg

    path = tmp_path / "foreign_0.mcap"
    rec = McapRecorder(path)
    rec.declare(HOUSEHOLD.topic, "std_msgs/msg/String", [], schema_text="string data\n")
    rec.declare(EWH_POWER.topic, EWH_POWER.msg_type, [contract_qos_dict(EWH_POWER.qos)])
    for k in range(4):
        rec.add(HOUSEHOLD.topic, serialize_message(String(data=f"inputs {k}")), 2 * k)
        rec.add(EWH_POWER.topic, serialize_message(to_msg(EWH_POWER, {
            "stamp_s": 1.6e9 + 900.0 * k, "p_ewh_w": 0.0, "t_outlet_c": 50.0, "cutout": 0.0,
            "u_applied": 0.0, "decided_by": 0.0})), 2 * k + 1)
    rec.close()
    assert analyze_cli.main([str(path)]) == 1
    err = capsys.readouterr().err
    assert f"found: {EWH_POWER.topic} ({EWH_POWER.msg_type}, 4 messages); " \
           f"{HOUSEHOLD.topic} (std_msgs/msg/String, 4 messages)" in err, err
    assert (f"{HOUSEHOLD.topic}: 4 message(s) skipped, first {HOUSEHOLD.topic} at log time 0 ns: schema "
            f"std_msgs/msg/String (cdr), expected {HOUSEHOLD.msg_type}") in err, err


def small_disk(path: Path, size: str):
    """A tmpfs of `size` mounted at `path` (root only), unmounted on exit."""
    import contextlib

    @contextlib.contextmanager
    def mounted():
        if os.geteuid() != 0:
            pytest.skip("mounting a small tmpfs needs root")
        path.mkdir()
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], check=True)
        try:
            yield path
        finally:
            subprocess.run(["umount", "-l", str(path)], check=True)
    return mounted()


def _inputs(k: int, rng) -> bytes:
    from rclpy.serialization import serialize_message

    from msg_schemas.convert import to_msg

    return serialize_message(to_msg(HOUSEHOLD, {"stamp_s": 1.6e9 + 900.0 * k, "pv_w": rng.random(),
                                                "load_w": rng.random(), "draw_l": rng.random(),
                                                "f_e": rng.random(), "f_p_w": rng.random()}))


@pytest.mark.parametrize("filled_by", ["the recording", "another file"])
def test_a_full_disk_closes_the_recording_at_its_last_complete_chunk(tmp_path, filled_by):
    import random

    from ewh_control.recording.bag import RecordingWriteError

    rng = random.Random(1)
    with small_disk(tmp_path / "disk", "200k") as disk:
        path = disk / "run" / "run_0.mcap"
        rec = McapRecorder(path, chunk_size=4096)
        rec.declare(HOUSEHOLD.topic, HOUSEHOLD.msg_type, [contract_qos_dict(HOUSEHOLD.qos)])
        sent = []
        if filled_by == "another file":
            for k in range(100):
                sent.append(_inputs(k, rng))
                rec.add(HOUSEHOLD.topic, sent[-1], k)
            with pytest.raises(OSError):  # the disk fills up beside the recording
                (disk / "filler").write_bytes(bytes(400_000))
        with pytest.raises(RecordingWriteError) as err:
            for k in range(len(sent), 100_000):  # the bound only guards against a hang
                sent.append(_inputs(k, rng))
                rec.add(HOUSEHOLD.topic, sent[-1], k)
        message = str(err.value)
        assert f"{path}: cannot write (No space left on device); the recording is closed at its last " \
               f"complete chunk with " in message and f"of the {len(sent)} messages received" in message
        kept = [m for m in read_log(path)]
        assert all(m.problem is None for m in kept)
        assert f"with {len(kept)} of" in message and 0 < len(kept) < len(sent)
        assert [m.log_time_ns for m in kept] == list(range(len(kept)))
        info = yaml.safe_load((path.parent / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert info["message_count"] == len(kept) == rec.counts()[HOUSEHOLD.topic]
        assert sorted(p.name for p in path.parent.iterdir()) == ["metadata.yaml", "run_0.mcap"]
        rec.close()  # already closed: nothing more happens
        with pytest.raises(RecordingError, match="closed"):
            rec.add(HOUSEHOLD.topic, sent[0], 0)


def test_a_recording_that_cannot_start_says_so(tmp_path):
    from ewh_control.recording.bag import RecordingWriteError

    with small_disk(tmp_path / "disk", "16k") as disk:
        with pytest.raises(RecordingWriteError, match=f"{disk / 'x_0.mcap'}: cannot start the recording "
                                                      r"\(No space left on device\)"):
            McapRecorder(disk / "x_0.mcap")
        assert list(disk.iterdir()) == []


@pytest.mark.parametrize("one_process", [False, True])
def test_a_full_disk_during_a_run_stops_it_with_a_clear_error(ros_domain, dds_shm_cleanup, tmp_path,
                                                              one_process):
    """A week records ~180 kB: on a 160 kB disk the recorder meets a full disk mid-run."""
    with small_disk(tmp_path / "disk", "160k") as disk:
        out = subprocess.run([sys.executable, "-m", "ewh_control.launch.single", "--days", "7", "--controller",
                              "hc", "--runs-dir", str(disk), "--domain-id", str(ros_domain),
                              *(["--one-process"] if one_process else [])],
                             capture_output=True, text=True, timeout=300, cwd=ROOT)
        assert out.returncode == 1
        for module in ("recorder_node.py", "bag.py", "launch.py"):  # no traceback of the recording
            assert f"{module}\"" not in out.stderr, out.stderr
        assert "cannot write (No space left on device); the recording is closed at its last " \
               "complete chunk" in out.stderr, out.stderr
        assert "error: the recorder stopped: " in out.stderr and "the run is stopped" in out.stderr
        (folder,) = disk.iterdir()
        mcap = mcap_of(folder)
        assert {p.name for p in folder.iterdir()} == {"metadata.yaml", mcap.name}  # no summary.json
        kept = list(read_log(mcap))
        assert kept and all(m.problem is None for m in kept)
        info = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert info["message_count"] == len(kept) < 6 * WEEK_STEPS
        again = subprocess.run([sys.executable, "-m", "ewh_control.launch.single", "--days", "7", "--runs-dir",
                                str(disk), "--domain-id", str(ros_domain), "--one-process"],
                               capture_output=True, text=True, timeout=300, cwd=ROOT)
        assert again.returncode == 1 and "Traceback" not in again.stderr, again.stderr
        # what the first run's closing left free decides whether the second recording can start
        # (chunk boundaries follow the messages' arrival order): either error is clear and whole
        assert ("cannot start the recording (No space left on device)" in again.stderr
                or "cannot write (No space left on device)" in again.stderr), again.stderr
        for f in disk.iterdir():  # no empty or half-written file: nothing, or a readable recording
            if any(f.iterdir()):
                assert {p.name for p in f.iterdir()} == {"metadata.yaml", mcap_of(f).name}, f
                assert all(m.problem is None for m in read_log(mcap_of(f)))


def test_recorder_refuses_a_topic_outside_the_contract(ros_domain):
    out = subprocess.run([sys.executable, "-m", "ewh_control.recording.recorder_node", "--ros-args",
                          "-p", "topics:=/ewh/nope", "-p", "output:=/nonexistent/never.mcap"],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 2 and "parameter topics" in out.stderr and "/ewh/nope" in out.stderr
    assert "Traceback" not in out.stderr


def test_truncated_foreign_and_missing_files_give_clear_errors(recorded_week, tmp_path, capsys):
    folder, _ = recorded_week
    data = mcap_of(folder).read_bytes()
    cases = {"truncated.mcap": (data[: len(data) // 2], "truncated MCAP file.*recover"),
             "foreign.mcap": (b"PK\x03\x04 not a recording" * 10, "not an MCAP file"),
             "empty.mcap": (b"", "not an MCAP file")}
    for name, (content, pattern) in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(RecordingError, match=pattern):
            read_log(tmp_path / name)
        assert analyze_cli.main([str(tmp_path / name)]) == 1
        assert "error: " in capsys.readouterr().err
    with pytest.raises(RecordingError, match="cannot read"):
        read_log(tmp_path / "absent.mcap")
    from mcap.reader import make_reader
    with open(mcap_of(folder), "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[1]
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2   # inside a chunk's compressed data
    corrupt = bytearray(data)
    corrupt[middle: middle + 64] = bytes(64)
    (tmp_path / "corrupt.mcap").write_bytes(bytes(corrupt))
    with pytest.raises(RecordingError, match="corrupted MCAP file"):
        list(read_log(tmp_path / "corrupt.mcap"))


def test_gaps_wrong_schemas_and_foreign_topics_are_named(tmp_path):
    """A log with missing steps, a record of another schema and a stranger topic: named, skipped."""
    from rclpy.serialization import serialize_message

    from ewh_control.launch.replay import inputs_only
    from msg_schemas.convert import to_msg

    path = tmp_path / "gappy_0.mcap"
    rec = McapRecorder(path)
    for record in (HOUSEHOLD, EWH_POWER):
        rec.declare(record.topic, record.msg_type, [contract_qos_dict(record.qos)])
    rec.declare("/stranger", HOUSEHOLD.msg_type, [])
    t0 = 1633039200.0
    for k in [0, 1, 2, 5, 6, 7]:  # steps 3 and 4 missing
        stamp = t0 + 900.0 * k
        rec.add(HOUSEHOLD.topic, serialize_message(to_msg(HOUSEHOLD, {
            "stamp_s": stamp, "pv_w": 0.0, "load_w": 500.0, "draw_l": 0.0, "f_e": 0.0, "f_p_w": 0.0})), k * 10)
        rec.add(EWH_POWER.topic, serialize_message(to_msg(EWH_POWER, {
            "stamp_s": stamp, "p_ewh_w": 2400.0, "t_outlet_c": 50.0, "cutout": 0.0, "u_applied": 1.0,
            "decided_by": 0.0})), k * 10 + 1)
    rec.add(EWH_POWER.topic, serialize_message(to_msg(HOUSEHOLD, {   # wrong schema
        "stamp_s": t0, "pv_w": 0.0, "load_w": 0.0, "draw_l": 0.0, "f_e": 0.0, "f_p_w": 0.0})), 100)
    rec.add("/stranger", serialize_message(to_msg(HOUSEHOLD, {
        "stamp_s": t0, "pv_w": 0.0, "load_w": 0.0, "draw_l": 0.0, "f_e": 0.0, "f_p_w": 0.0})), 101)
    rec.close()
    problems = [(m.topic, m.log_time_ns, m.problem) for m in read_log(path) if m.problem]
    assert problems == [(EWH_POWER.topic, 100, f"fields '{HOUSEHOLD.label}', expected '{EWH_POWER.label}'"),
                        ("/stranger", 101, "topic is not in the contract")]
    summary, warnings, _ = analyze(path)
    assert summary["metered_steps"] == 6
    assert any("2 step(s) of 900 s missing (2 after stamp 1633041000)" in w for w in warnings), warnings
    assert any(w.startswith(f"{EWH_POWER.topic}: 1 message(s) skipped") and "log time 100 ns" in w
               for w in warnings), warnings
    with pytest.raises(RecordingError, match="cannot drive the loop.*2 step"):
        inputs_only(path, ["--no-record"])
