"""Foxglove: the shipped layout plots real fields against the simulated stamp, and the live view
serves a run on 127.0.0.1."""

import asyncio
import json
import re
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

from ewh_control.recording import foxglove_layout
from msg_schemas import hardware
from msg_schemas.contract import CLOCK, RECORDS, resolve

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "docs" / "foxglove" / "ewh_layout.json"
RECORD_BY_TOPIC = {resolve(r.topic): r for r in RECORDS + hardware.RECORDS}   # root namespace
CLOCK_TOPIC = resolve(CLOCK.topic)
SUBPROTOCOL = "foxglove.sdk.v1"   # what foxglove-sdk's server speaks (the app's current protocol)


def mosaic_leaves(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    return mosaic_leaves(node["first"]) + mosaic_leaves(node["second"])


def scripts_of(layout: dict) -> dict[str, tuple[list[str], str]]:
    """output topic -> (input topics, source) of the layout's user scripts."""
    out = {}
    for script in layout["userNodes"].values():
        source = script["sourceCode"]
        output = re.search(r'export const output = "([^"]+)"', source).group(1)
        out[output] = (json.loads(re.search(r"export const inputs = (\[[^\]]*\])", source).group(1)), source)
    return out


def named_field(value: str, scripts: dict) -> tuple[str, str]:
    """(topic, field) a message path of the layout names: a record's data[i], or a script's output field."""
    m = re.fullmatch(r"(/[a-z0-9_/]+)\.data\[(\d+)\]", value)
    if m is not None:
        return m.group(1), RECORD_BY_TOPIC[m.group(1)].fields[int(m.group(2))]
    topic, field = value.rsplit(".", 1)
    assert topic in scripts and f"{field}: number" in scripts[topic][1], value
    return topic, field


def test_shipped_layout_is_current_and_every_series_names_a_contract_field(tmp_path):
    assert foxglove_layout.main(["--out", str(LAYOUT), "--check"]) == 0
    stale = tmp_path / "layout.json"
    stale.write_text(LAYOUT.read_text().replace('"custom"', '"timestamp"'))
    assert foxglove_layout.main(["--out", str(stale), "--check"]) == 1
    layout = json.loads(LAYOUT.read_text())
    assert sorted(mosaic_leaves(layout["layout"])) == sorted(layout["configById"])
    scripts = scripts_of(layout)
    for inputs, _ in scripts.values():
        assert set(inputs) <= set(RECORD_BY_TOPIC), inputs
    plotted = set()
    for panel in layout["configById"].values():
        assert panel["foxglovePanelTitle"] and panel["paths"]
        for s in panel["paths"]:
            topic, field = named_field(s["value"], scripts)
            if topic in RECORD_BY_TOPIC:
                assert field in s["label"], (s["value"], field, s["label"])   # data[i] is the labelled field
            plotted.add((topic, field))
    for wanted in [("/ewh/state", "t_backup_c"), ("/tariff/summary", "mmp_kw"), ("/tariff/summary", "bill_eur"),
                   (foxglove_layout.ELEMENT_TOPIC, "p_ewh_w"), (foxglove_layout.NET_TOPIC, "month_peak_kw")]:
        assert wanted in plotted, wanted
    band = scripts[foxglove_layout.BAND_TOPIC][1]
    assert "t_min_c: 45" in band and "t_max_c: 55" in band              # the shipped band (Eq. 10)
    element = scripts[foxglove_layout.ELEMENT_TOPIC][1]                 # simulation and real heater
    for record in (foxglove_layout.EWH_POWER, foxglove_layout.HEATER):
        assert f"p_ewh_w: d[{record.fields.index('p_ewh_w')}]" in element


def test_every_plot_runs_against_the_simulated_stamp_not_the_receive_time():
    """A recording's log time is wall time (three simulated days in a few seconds): each plot is an
    XY plot whose x is a stamp_s, and since Foxglove pairs x and y values by their order, each
    series comes from the x-axis topic's messages or from a script answering each of them once."""
    layout = foxglove_layout.layout()
    scripts = scripts_of(layout)
    for title, panel in layout["configById"].items():
        assert panel["xAxisVal"] == "custom" and panel["xAxisPath"]["enabled"], title
        x_topic, x_field = named_field(panel["xAxisPath"]["value"], scripts)
        assert x_field == "stamp_s", title
        for s in panel["paths"]:
            assert s.get("timestampMethod") is None, (title, s["value"])
            topic, _ = named_field(s["value"], scripts)
            if topic != x_topic:
                inputs, source = scripts[topic]
                assert inputs == [x_topic] and "undefined" not in source, (title, s["value"])
    for output, (inputs, source) in scripts.items():   # a script's stamp_s is its inputs' stamp_s
        taken = {int(i) for i in re.findall(r"stamp_s(?::|\s*=)\s*d\[(\d+)\]", source)}
        assert taken <= {RECORD_BY_TOPIC[t].fields.index("stamp_s") for t in inputs}, output
        assert taken or "stamp_s" not in source, output
    ns = foxglove_layout.layout(ns="/heater2")["configById"]["Plot!mmp"]["xAxisPath"]["value"]
    assert ns == "/heater2/tariff/summary.data[0]"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def watch(port: int, proc: subprocess.Popen, timeout_s: float) -> tuple[dict, dict, list]:
    """Connect as the Foxglove app does, subscribe to every channel, collect until the run ends."""
    import websockets

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None)
            break
        except OSError:
            assert proc.poll() is None and time.monotonic() < deadline, "no Foxglove server came up"
            await asyncio.sleep(0.05)
    info, channels, messages = None, {}, []
    async with ws:
        while info is None or len(channels) < len(RECORD_BY_TOPIC) + 1:
            frame = json.loads(await asyncio.wait_for(ws.recv(), 10))
            if frame["op"] == "serverInfo":
                info = frame
            elif frame["op"] == "advertise":
                channels.update({c["id"]: c for c in frame["channels"]})
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": cid, "channelId": cid} for cid in channels]}))
        while proc.poll() is None and time.monotonic() < deadline:
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.5)
            except asyncio.TimeoutError:
                continue
            except websockets.ConnectionClosed:   # the launcher stopped the server: the run is over
                break
            if isinstance(frame, bytes) and frame[0] == 0x01:     # messageData
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                messages.append((channels[sub_id]["topic"], log_time, frame[13:]))
    return info, channels, messages


def test_launcher_serves_a_run_to_a_foxglove_client_on_localhost(ros_domain):
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64MultiArray

    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "ewh_control.launch", "--days", "10", "--controller", "hc",
                             "--no-record", "--foxglove", str(port)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        info, channels, messages = asyncio.run(watch(port, proc, timeout_s=240))
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, out + err
    assert info["name"] == "ewh_control"
    topics = {c["topic"]: c for c in channels.values()}
    assert set(topics) == set(RECORD_BY_TOPIC) | {CLOCK_TOPIC}
    assert all(c["encoding"] == "cdr" and c["schemaEncoding"] == "ros2msg" and "float64[]" in c["schema"]
               for t, c in topics.items() if t != CLOCK_TOPIC)
    stamps: dict[str, list[float]] = {}
    for topic, _, payload in messages:
        if topic == CLOCK_TOPIC:
            deserialize_message(payload, Clock)
            continue
        msg = deserialize_message(payload, Float64MultiArray)
        assert msg.layout.dim[0].label == RECORD_BY_TOPIC[topic].label
        stamps.setdefault(topic, []).append(msg.data[0])
    for record in RECORDS:                       # every record of the loop came through, in order
        assert stamps.get(resolve(record.topic)), f"no message on {record.topic}"
        assert stamps[resolve(record.topic)] == sorted(stamps[resolve(record.topic)])
    assert len(stamps["/ewh/state"]) >= 96       # at least a simulated day reached the client
    print(f"Foxglove client: {len(messages)} messages, {len(stamps['/ewh/state'])} of 960 tank states")


def test_foxglove_node_serves_only_localhost_and_forwards_what_it_receives(ros_domain):
    import rclpy
    from rclpy.node import Node

    from ewh_control import foxglove_node
    from msg_schemas.convert import to_msg
    from msg_schemas.hardware import FALLBACK
    from msg_schemas.rosnode import record_publisher

    assert foxglove_node.HOST == "127.0.0.1"
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "ewh_control.foxglove_node", "--ros-args", "-p",
                             f"port:={port}"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rclpy.init()
    probe = Node("probe")
    pub = record_publisher(probe, FALLBACK)

    async def one_fallback_event():
        import websockets

        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL]) as ws:
            channels = {}
            while resolve(FALLBACK.topic) not in channels:
                frame = json.loads(await asyncio.wait_for(ws.recv(), 20))
                if frame["op"] == "advertise":
                    channels.update({c["topic"]: c["id"] for c in frame["channels"]})
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 7, "channelId": channels[resolve(FALLBACK.topic)]}]}))
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:   # the node spins once it forwards a message
                pub.publish(to_msg(FALLBACK, {f: 1.0 for f in FALLBACK.fields}))
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.2)
                except asyncio.TimeoutError:
                    continue
                if isinstance(frame, bytes) and frame[0] == 0x01:
                    return frame
            raise AssertionError("no message forwarded")

    try:
        line = proc.stdout.readline()
        assert line.strip() == f"foxglove: ws://127.0.0.1:{port}", line + proc.stderr.read()
        listening = [c for c in subprocess.run(["ss", "-ltnH"], capture_output=True, text=True).stdout.splitlines()
                     if f":{port} " in c + " "]
        assert listening and all("127.0.0.1:" in c for c in listening), listening
        frame = asyncio.run(one_fallback_event())
        assert struct.unpack_from("<I", frame, 1)[0] == 7
    finally:
        probe.destroy_node()
        rclpy.try_shutdown()
        proc.send_signal(2)
        _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0 and "Traceback" not in err, err
