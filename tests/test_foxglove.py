"""Foxglove: the shipped layout plots real fields against the simulated stamp, and the live view
serves a run on 127.0.0.1 to clients of both WebSocket subprotocols on one port."""

import asyncio
import json
import math
import re
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ewh_control.foxglove import layout as foxglove_layout
from ewh_control.foxglove import v1 as foxglove_v1
from msg_schemas import hardware
from msg_schemas.contract import CLOCK, RECORDS, resolve

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "docs" / "foxglove" / "ewh_layout.json"
RECORD_BY_TOPIC = {resolve(r.topic): r for r in RECORDS + hardware.RECORDS}   # root namespace
CLOCK_TOPIC = resolve(CLOCK.topic)
SUBPROTOCOLS = (foxglove_v1.SDK, foxglove_v1.V1)   # the Foxglove app's; Lichtblick's and ws-protocol's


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


def handshake(*lines: str) -> bytes:
    return ("GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n"
            + "".join(f"{line}\r\n" for line in lines) + "\r\n").encode()


def test_the_router_gives_each_handshake_to_the_server_of_its_subprotocol():
    sdk, v1 = foxglove_v1.SDK, foxglove_v1.V1
    assert foxglove_v1.backend_for(handshake("Sec-WebSocket-Protocol: foxglove.websocket.v1")) == v1
    assert foxglove_v1.backend_for(handshake("sec-websocket-protocol:foxglove.websocket.v1 , x")) == v1
    assert foxglove_v1.backend_for(handshake("Sec-WebSocket-Protocol: foxglove.sdk.v1, foxglove.websocket.v1")) == sdk
    assert foxglove_v1.backend_for(handshake("Sec-WebSocket-Protocol: foxglove.websocket.v1",
                                             "Sec-WebSocket-Protocol: foxglove.sdk.v1")) == sdk
    assert foxglove_v1.backend_for(handshake()) == sdk                  # the SDK refuses it, as alone
    assert foxglove_v1.backend_for(handshake("Sec-WebSocket-Protocol: foxglove.websocket.v10")) == sdk
    assert foxglove_v1.backend_for(handshake("X-Sec-WebSocket-Protocol: foxglove.websocket.v1")) == sdk


def test_a_v1_client_gets_the_messages_in_order_and_a_slow_one_loses_the_oldest(monkeypatch):
    """foxglove_v1 without ROS: what `publish` is given reaches a subscribed v1 client in order,
    and a backlog beyond BACKLOG drops its oldest messages, counted."""
    import threading

    import websockets

    monkeypatch.setattr(foxglove_v1, "BACKLOG", 2)
    channel = {"topic": "/t", "encoding": "cdr", "schemaName": "std_msgs/msg/Empty", "schema": "",
               "schemaEncoding": "ros2msg"}
    server = foxglove_v1.DualServer("test", "127.0.0.1", 0, free_port(), {"t": channel})

    async def client() -> list[bytes]:
        async with websockets.connect(f"ws://127.0.0.1:{server.port}", subprotocols=[foxglove_v1.V1]) as ws:
            (cid,) = (await advertised(ws, 1))[1]
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 3, "channelId": cid}]}))
            while True:                     # until the server forwards: the subscription is in
                server.publish("t", b"probe")
                try:
                    if (await asyncio.wait_for(ws.recv(), 0.2))[13:] == b"probe":
                        break
                except asyncio.TimeoutError:
                    continue
            gate = threading.Event()        # hold the server's loop: the five arrive at once
            server._loop.call_soon_threadsafe(gate.wait)
            for i in range(1, 6):
                server.publish("t", str(i).encode())
            gate.set()
            got = []
            while b"5" not in got:
                frame = await asyncio.wait_for(ws.recv(), 20)
                assert struct.unpack_from("<BI", frame) == (0x01, 3)
                if frame[13:] != b"probe":
                    got.append(frame[13:])
            return got

    try:
        assert asyncio.run(client()) == [b"4", b"5"]
        assert server.dropped == 3
    finally:
        server.stop()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def decoder_for(channel: dict):
    """Decode a channel's messages as a client does: with the schema the server advertised."""
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    assert channel["encoding"] == "cdr" and channel["schemaEncoding"] == "ros2msg", channel
    schema = Schema(id=1, name=channel["schemaName"], encoding="ros2msg", data=channel["schema"].encode())
    return DecoderFactory().decoder_for("cdr", schema)


async def connect(port: int, subprotocol: str, proc: subprocess.Popen, timeout_s: float):
    import websockets

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[subprotocol], max_size=None)
        except OSError:
            assert proc.poll() is None and time.monotonic() < deadline, "no Foxglove server came up"
            await asyncio.sleep(0.05)


async def advertised(ws, wanted: int) -> tuple[dict, dict]:
    """serverInfo and the channels by id, once `wanted` channels are advertised."""
    info, channels = None, {}
    while info is None or len(channels) < wanted:
        frame = json.loads(await asyncio.wait_for(ws.recv(), 20))
        if frame["op"] == "serverInfo":
            info = frame
        elif frame["op"] == "advertise":
            channels.update({c["id"]: c for c in frame["channels"]})
    return info, channels


async def watch(port: int, subprotocol: str, proc: subprocess.Popen, timeout_s: float) -> dict:
    """Connect with `subprotocol`, subscribe to every channel, collect until the run ends."""
    import websockets

    deadline = time.monotonic() + timeout_s
    ws = await connect(port, subprotocol, proc, timeout_s)
    messages = []
    async with ws:
        info, channels = await advertised(ws, len(RECORD_BY_TOPIC) + 1)
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 100 + cid, "channelId": cid} for cid in channels]}))
        while proc.poll() is None and time.monotonic() < deadline:
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.5)
            except asyncio.TimeoutError:
                continue
            except websockets.ConnectionClosed:   # the launcher stopped the server: the run is over
                break
            if isinstance(frame, bytes) and frame[0] == 0x01:     # messageData
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                messages.append((channels[sub_id - 100], log_time, frame[13:]))
    return {"subprotocol": ws.subprotocol, "info": info, "channels": channels, "messages": messages}


def key(values) -> tuple:
    return tuple("nan" if math.isnan(v) else v for v in values)


def test_one_port_serves_a_run_to_clients_of_both_subprotocols(ros_domain, tmp_path):
    """A foxglove.sdk.v1 client (the Foxglove app) and a foxglove.websocket.v1 client (Lichtblick)
    on the same port at once: each decodes, with the advertised schemas, the values the loop
    published (the run's recording holds them)."""
    from ewh_control.recording.bag_reader import read_log

    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "ewh_control.launch.single", "--days", "10", "--controller", "hc",
                             "--runs-dir", str(tmp_path), "--no-progress", "--foxglove", str(port)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    async def both():
        return await asyncio.gather(*(watch(port, sp, proc, timeout_s=240) for sp in SUBPROTOCOLS))

    try:
        seen = asyncio.run(both())
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0 and "Traceback" not in err, out + err
    (mcap,) = tmp_path.glob("*/*.mcap")
    published: dict[tuple[str, float], set] = {}
    clock = []
    for logged in read_log(mcap):
        assert logged.problem is None, logged
        if logged.topic == CLOCK.topic:
            clock.append(logged.value)
            continue
        record = RECORD_BY_TOPIC[resolve(logged.topic)]
        published.setdefault((resolve(logged.topic), logged.value["stamp_s"]), set()).add(
            key(logged.value[f] for f in record.fields))
    for client, subprotocol in zip(seen, SUBPROTOCOLS):
        assert client["subprotocol"] == subprotocol
        assert client["info"]["name"] == "ewh_control"
        topics = {c["topic"]: c for c in client["channels"].values()}
        assert set(topics) == set(RECORD_BY_TOPIC) | {CLOCK_TOPIC}
        assert all("float64[]" in c["schema"] for t, c in topics.items() if t != CLOCK_TOPIC)
        decoders = {cid: decoder_for(c) for cid, c in client["channels"].items()}
        stamps: dict[str, list[float]] = {}
        for channel, _, payload in client["messages"]:
            msg = decoders[channel["id"]](payload)
            topic = channel["topic"]
            if topic == CLOCK_TOPIC:
                assert min(clock) <= msg.clock.sec + msg.clock.nanosec * 1e-9 <= max(clock)
                continue
            assert msg.layout.dim[0].label == RECORD_BY_TOPIC[topic].label
            assert key(msg.data) in published[(topic, msg.data[0])], (subprotocol, topic, msg.data)
            stamps.setdefault(topic, []).append(msg.data[0])
        for record in RECORDS:                   # every record of the loop came through, in order
            assert stamps.get(resolve(record.topic)), f"{subprotocol}: no message on {record.topic}"
            assert stamps[resolve(record.topic)] == sorted(stamps[resolve(record.topic)])
        assert len(stamps["/ewh/state"]) >= 96   # at least a simulated day reached the client
        print(f"{subprotocol} client: {len(client['messages'])} messages, "
              f"{len(stamps['/ewh/state'])} of 960 tank states")


def listening(pid: int) -> list[str]:
    """host:port of every TCP socket process `pid` listens on (from /proc, as ss -ltnp would)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = fd.readlink().name
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for row in Path(table).read_text().splitlines()[1:]:
            cols = row.split()
            if cols[3] == "0A" and cols[9] in inodes:          # LISTEN
                host, port = cols[1].split(":")
                raw = bytes.fromhex(host)
                addr = (socket.inet_ntop(socket.AF_INET, raw[::-1]) if len(raw) == 4 else
                        socket.inet_ntop(socket.AF_INET6, b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))))
                found.append(f"{addr}:{int(port, 16)}")
    return found


def test_foxglove_node_serves_only_localhost_and_forwards_what_it_receives(ros_domain):
    import rclpy
    import websockets
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from ewh_control.foxglove import node as foxglove_node
    from msg_schemas.convert import to_msg
    from msg_schemas.hardware import FALLBACK
    from msg_schemas.rosnode import record_publisher

    assert foxglove_node.HOST == "127.0.0.1"
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "ewh_control.foxglove.node", "--ros-args", "-p",
                             f"port:={port}"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rclpy.init()
    probe = Node("probe")
    pub = record_publisher(probe, FALLBACK)

    async def one_fallback_event(subprotocol: str) -> tuple[int, object]:
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[subprotocol]) as ws:
            assert ws.subprotocol == subprotocol
            _, channels = await advertised(ws, len(RECORD_BY_TOPIC) + 1)
            (channel,) = (c for c in channels.values() if c["topic"] == resolve(FALLBACK.topic))
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channel["id"]}]}))
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:   # the node spins once it forwards a message
                pub.publish(to_msg(FALLBACK, {f: float(i + 1) for i, f in enumerate(FALLBACK.fields)}))
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.2)
                except asyncio.TimeoutError:
                    continue
                if isinstance(frame, bytes) and frame[0] == 0x01:
                    return struct.unpack_from("<I", frame, 1)[0], decoder_for(channel)(frame[13:])
            raise AssertionError(f"{subprotocol}: no message forwarded")

    async def refused() -> bool:
        try:
            async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.other.v9"]):
                return False
        except websockets.InvalidHandshake:
            return True

    try:
        line = proc.stdout.readline()
        assert line.strip() == f"foxglove: ws://127.0.0.1:{port}", line + proc.stderr.read()
        sockets = listening(proc.pid)      # the router's port and, behind it, the two libraries'
        assert f"127.0.0.1:{port}" in sockets and len(sockets) == 3, sockets
        assert all(s.startswith("127.0.0.1:") for s in sockets), sockets
        assert asyncio.run(refused())
        for subprotocol in SUBPROTOCOLS:
            sub_id, msg = asyncio.run(one_fallback_event(subprotocol))
            assert sub_id == 7 and list(msg.data) == [float(i + 1) for i in range(len(FALLBACK.fields))]
            assert msg.layout.dim[0].label == FALLBACK.label
        with pytest.raises(ValueError, match=f"parameter port: cannot serve Foxglove on 127.0.0.1:{port}"):
            foxglove_node.FoxgloveNode(parameter_overrides=[Parameter("port", value=port)])   # port in use
    finally:
        probe.destroy_node()
        rclpy.try_shutdown()
        proc.send_signal(2)
        _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0 and "Traceback" not in err, err
