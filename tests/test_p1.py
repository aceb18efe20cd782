"""P1 telegrams (Belgian e-MUCS / DSMR 5): parsing, and the reader -> tariff monitor chain over TCP."""

import math
import re
import socket
import threading
import time

import pytest
from dsmr_parser.parsers import TelegramParser

from ewh_control.hardware.p1 import Backoff, Source, TelegramStream, read_forever
from tariff_monitor.live import LiveMeterInputs

# A Fluvius e-MUCS telegram as a P1 dongle delivers it (CRLF line ends, CRC-16 after '!').
RECORDED = (
    "/FLU5\\253769484_A\r\n"
    "\r\n"
    "0-0:96.1.4(50217)\r\n"
    "0-0:96.1.1(3153414733313031303231363035)\r\n"
    "0-0:1.0.0(200512135409S)\r\n"
    "1-0:1.8.1(000000.034*kWh)\r\n"
    "1-0:1.8.2(000015.758*kWh)\r\n"
    "1-0:2.8.1(000000.000*kWh)\r\n"
    "1-0:2.8.2(000000.011*kWh)\r\n"
    "1-0:1.4.0(02.351*kW)\r\n"
    "1-0:1.6.0(200509134558S)(02.589*kW)\r\n"
    "0-0:98.1.0(3)(1-0:1.6.0)(1-0:1.6.0)(200501000000S)(200423192538S)(03.695*kW)(200401000000S)"
    "(200305122139S)(05.980*kW)(200301000000S)(200210035421W)(04.318*kW)\r\n"
    "0-0:96.14.0(0001)\r\n"
    "1-0:1.7.0(00.518*kW)\r\n"
    "1-0:2.7.0(00.000*kW)\r\n"
    "1-0:21.7.0(00.518*kW)\r\n"
    "1-0:22.7.0(00.000*kW)\r\n"
    "1-0:32.7.0(234.7*V)\r\n"
    "1-0:31.7.0(002.36*A)\r\n"
    "0-0:96.3.10(1)\r\n"
    "0-0:17.0.0(999.9*kW)\r\n"
    "1-0:31.4.0(999*A)\r\n"
    "0-0:96.13.0()\r\n"
    "0-1:24.1.0(003)\r\n"
    "0-1:96.1.1(37464C4F32313139303333373331)\r\n"
    "0-1:24.4.0(1)\r\n"
    "0-1:24.2.3(200512134558S)(00112.384*m3)\r\n"
    "!68C3\r\n"
)


def telegram(offtake_kw: float, injection_kw: float, average_kw: float) -> str:
    """The recorded telegram with other power values and a recomputed CRC."""
    text = RECORDED.split("!")[0]
    text = re.sub(r"1-0:1\.7\.0\([\d.]+", f"1-0:1.7.0({offtake_kw:06.3f}", text)
    text = re.sub(r"1-0:2\.7\.0\([\d.]+", f"1-0:2.7.0({injection_kw:06.3f}", text)
    text = re.sub(r"1-0:1\.4\.0\([\d.]+", f"1-0:1.4.0({average_kw:06.3f}", text)
    return text + "!" + f"{TelegramParser.crc16(text + '!'):04X}\r\n"


def test_recorded_telegram_gives_net_power_quarter_average_and_month_peak():
    values, errors = TelegramStream().feed(RECORDED.encode())
    assert errors == []
    assert values == [{"net_w": 518.0, "quarter_avg_w": 2351.0, "month_peak_w": 2589.0}]


def test_injection_is_negative_net_power_and_split_chunks_are_framed():
    stream = TelegramStream()
    data = ("garbage from mid-telegram\r\n!1234\r\n" + telegram(0.0, 1.25, 0.0)).encode()
    got = []
    for i in range(0, len(data), 37):   # the way a socket delivers it: arbitrary chunks
        values, errors = stream.feed(data[i:i + 37])
        assert errors == []
        got += values
    assert got == [{"net_w": -1250.0, "quarter_avg_w": 0.0, "month_peak_w": 2589.0}]


def test_corrupted_telegram_is_rejected_by_its_crc():
    damaged = RECORDED.replace("1-0:1.7.0(00.518", "1-0:1.7.0(09.518")
    values, errors = TelegramStream().feed(damaged.encode())
    assert values == [] and len(errors) == 1 and "CRC" in errors[0]


@pytest.mark.parametrize("spec, named", [("localhost:2000", "tcp://host:port"),
                                         ("tcp://:2000", "tcp://host:port"),
                                         ("tcp://dongle:http", "tcp://host:port")])
def test_bad_source_names_the_parameter(spec, named):
    with pytest.raises(ValueError, match=f"parameter source.*{re.escape(named)}"):
        Source(spec)


def test_backoff_doubles_to_its_limit_and_resets():
    b = Backoff(0.5, 3.0)
    assert [b.next() for _ in range(5)] == [0.5, 1.0, 2.0, 3.0, 3.0]
    b.reset()
    assert b.next() == 0.5


def test_live_meter_inputs_prefer_the_meters_average_then_the_sample_mean():
    m = LiveMeterInputs(period_s=900.0, stale_s=60.0)
    for k in range(90):                       # a telegram every 10 s: 1 kW net, meter says 1.1 kW
        m.add_grid(900.0 + 10.0 * k, 1000.0, 1100.0)
        m.add_heater(900.0 + 10.0 * k, 2400.0 if k < 45 else 0.0)
    period = m.close(900.0, 1800.0)
    assert period.net_source == "P1 quarter average"
    assert period.p_ewh_w == pytest.approx(1200.0)
    # EWH 1.2 kW, net 1.1 kW: PV covered 0.1 kW of the EWH (Eq. 6), load stands at 0
    assert (period.p_load_w, period.p_pv_w) == (0.0, pytest.approx(100.0))
    m2 = LiveMeterInputs(period_s=900.0, stale_s=60.0)
    for k in range(90):
        m2.add_grid(900.0 + 10.0 * k, -500.0 if k < 30 else 1000.0, math.nan)
    period = m2.close(900.0, 1800.0)
    assert period.net_source == "mean of P1 net power" and period.p_load_w == pytest.approx(500.0)
    assert "no heater power" in period.note
    assert LiveMeterInputs(900.0, 60.0).close(900.0, 1800.0) is None


class Dongle:
    """A P1-to-network dongle on 127.0.0.1: sends a telegram every `every_s`; drops each client
    after `per_connection` telegrams, as flaky Wi-Fi dongles do."""

    def __init__(self, every_s: float, per_connection: int, average_kw: float):
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.every_s, self.per_connection, self.average_kw = every_s, per_connection, average_kw
        self.connections = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.serve, daemon=True)
        self.thread.start()

    def serve(self):
        self.server.settimeout(0.2)
        while not self.stop.is_set():
            try:
                conn, _ = self.server.accept()
            except socket.timeout:
                continue
            self.connections += 1
            with conn:
                for _ in range(self.per_connection):
                    if self.stop.is_set():
                        break
                    try:
                        conn.sendall(telegram(0.8, 0.0, self.average_kw).encode())
                    except OSError:
                        break
                    time.sleep(self.every_s)

    def close(self):
        self.stop.set()
        self.thread.join(timeout=5)
        self.server.close()


def test_the_reader_loop_reconnects_after_a_drop_without_ros():
    """read_forever against a dongle that drops each client after 3 telegrams: every telegram's
    values, a 'lost' warning and a reconnect; it returns once stopped."""
    dongle = Dongle(every_s=0.05, per_connection=3, average_kw=3.2)
    items, stopping = [], threading.Event()
    reader = threading.Thread(target=read_forever, args=(Source(f"tcp://127.0.0.1:{dongle.port}"),
                                                         Backoff(0.05, 0.2), items.append, stopping, 0.2))
    reader.start()
    try:
        deadline = time.monotonic() + 20   # only a guard against a hang
        while sum(kind == "grid" for kind, _ in items) < 4 and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        stopping.set()
        reader.join(timeout=5)
        dongle.close()
    assert not reader.is_alive()
    grid = [v for kind, v in items if kind == "grid"]
    assert len(grid) >= 4 and all(g["net_w"] == 800.0 and g["quarter_avg_w"] == 3200.0 for g in grid)
    texts = [text for kind, text in items if kind != "grid"]
    assert texts[0] == f"reading P1 telegrams from tcp://127.0.0.1:{dongle.port}"
    assert any("lost: the P1 dongle closed the connection; reconnecting in 0.05 s" in t for t in texts), texts
    assert texts.count(texts[0]) >= 2 and dongle.connections >= 2


def test_p1_reader_feeds_the_wall_clock_tariff_monitor_over_tcp(ros_domain):
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from ewh_control.hardware.p1_reader import P1ReaderNode
    from msg_schemas.contract import TARIFF
    from msg_schemas.hardware import GRID
    from msg_schemas.rosnode import record_subscription
    from tariff_monitor.monitor_node import TariffMonitorNode

    dongle = Dongle(every_s=0.1, per_connection=15, average_kw=3.2)
    rclpy.init()
    nodes = []
    try:
        reader = P1ReaderNode(parameter_overrides=[
            Parameter("source", value=f"tcp://127.0.0.1:{dongle.port}"),
            Parameter("reconnect_min_s", value=0.1), Parameter("reconnect_max_s", value=0.4)])
        monitor = TariffMonitorNode(parameter_overrides=[
            Parameter("clock_mode", value="wall"), Parameter("step_s", value=1.0),
            # a whole period: the meter's average stays fresh through a reconnect's gap (with
            # 0.5 s a slow reconnect left a period on the mean net power, 0.8 kW, once in CI)
            Parameter("stale_s", value=1.0)])
        probe = Node("probe")
        grid, tariff = [], []
        probe.subs = [record_subscription(probe, GRID, grid.append),
                      record_subscription(probe, TARIFF, tariff.append)]
        nodes = [reader, monitor, probe]
        executor = EventsExecutor()
        for node in nodes:
            executor.add_node(node)
        deadline = time.monotonic() + 20
        while (len(tariff) < 3 or dongle.connections < 2) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert dongle.connections >= 2, "the reader did not reconnect after the dongle dropped it"
        assert grid and all(g["net_w"] == 800.0 and g["quarter_avg_w"] == 3200.0 for g in grid)
        assert len(tariff) >= 3, f"{len(tariff)} periods metered"
        assert [t["stamp_s"] for t in tariff] == sorted({t["stamp_s"] for t in tariff})
        assert all(t["month_peak_kw"] == pytest.approx(3.2) for t in tariff)   # the meter's average
        assert tariff[-1]["offtake_kwh"] == pytest.approx(len(tariff) * 3.2 / 3600.0)
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        dongle.close()
