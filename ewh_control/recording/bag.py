"""Runs as MCAP files, rosbag2-compatible: the format, the recorder's writer and bag metadata.

Pure Python (mcap, mcap_ros2, yaml; no rclpy), so analysis and recovery work without ROS. A
recording is a rosbag2 folder: `<name>_0.mcap` (ros2msg schemas with full definitions, cdr
channels, small zstd chunks so a crash loses little) and `metadata.yaml` (rosbag2 bag info,
written atomically when the recording ends). Message log_time is the wall time the recorder
received it; publish_time is the simulated time it is about (a record's `stamp_s`, /clock's time).
Channels carry the full names the recorder resolved (`/heater2/ewh/power` in namespace /heater2).
Reading a recording is `bag_reader`'s, rebuilding a killed recorder's file `recover`'s.
"""

from __future__ import annotations

import math
import os
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import yaml
from mcap.writer import CompressionType, Writer

from ewh_control.atomic import write_atomically
from msg_schemas.contract import CLOCK, EWH_POWER, HOUSEHOLD, RECORDS, QosSpec
from msg_schemas.definitions import SCHEMA_ENCODING, definition

CHUNK_SIZE = 32 * 1024  # a SIGKILL loses at most the open chunk: ~200 records
METADATA_FILE = "metadata.yaml"
BAG_VERSION = 9  # rosbag2 Jazzy
PROFILE = "ros2"
LIBRARY = "ewh_control recorder"
MESSAGE_ENCODING = "cdr"

RECORD_BY_TOPIC = {r.topic: r for r in RECORDS}
CONTRACT_TOPICS = {CLOCK.topic: CLOCK, **RECORD_BY_TOPIC}
"""Every topic of the contract -> its Record or Topic (msg_type, qos)."""

# Fields a record had in recordings made before it grew (topic -> fields then, since when the
# others exist): such a message is read with the fields it lacks NaN (unknown), and a note says so.
EARLIER_FIELDS = {
    EWH_POWER.topic: (("stamp_s", "p_ewh_w", "t_outlet_c", "cutout"), "2026-12-15"),
    HOUSEHOLD.topic: (("stamp_s", "pv_w", "load_w", "draw_l"), "2026-12-14"),
}


class RecordingError(Exception):
    """A recording that cannot be read or written as asked; the message names file and cause."""


class RecordingWriteError(RecordingError):
    """A recording that could not be written on (a full disk); it was closed at its last
    complete chunk. `strerror` is the operating system's reason."""

    def __init__(self, message: str, strerror: str):
        super().__init__(message)
        self.strerror = strerror


def contract_topics(names: Iterable[str] | None = None) -> dict:
    """The contract entries to record: all of them, or the named subset (unknown names refused)."""
    if names is None:
        return dict(CONTRACT_TOPICS)
    names = list(names)
    unknown = [n for n in names if n not in CONTRACT_TOPICS]
    if unknown or not names:
        raise RecordingError(f"cannot record topic(s) {unknown or '(none given)'}; the contract has "
                             f"{sorted(CONTRACT_TOPICS)}")
    return {n: CONTRACT_TOPICS[n] for n in names}


# --- CDR: the stamp a message is about, read without decoding the whole message ---------------

def stamp_ns(msg_type: str, cdr: bytes) -> int | None:
    """Simulated time in ns of a raw contract message (record: stamp_s; Clock: its time).

    None when the bytes do not hold one (empty record, short or foreign data).
    """
    try:
        endian = "<" if cdr[1] == 1 else ">"
        if msg_type == CLOCK.msg_type:
            sec, nanosec = struct.unpack_from(endian + "iI", cdr, 4)
            ns = sec * 1_000_000_000 + nanosec
            return ns if ns >= 0 else None
        seconds = _first_float64(cdr, endian)
    except (IndexError, struct.error):
        return None
    if seconds is None or not math.isfinite(seconds) or seconds < 0:
        return None
    return int(round(seconds * 1e9))


def _first_float64(cdr: bytes, endian: str) -> float | None:
    """data[0] of a CDR Float64MultiArray (alignment is relative to the 4-byte header)."""
    off = 4

    def u32() -> int:
        nonlocal off
        off = 4 + ((off - 4 + 3) & ~3)
        (value,) = struct.unpack_from(endian + "I", cdr, off)
        off += 4
        return value

    for _ in range(u32()):          # layout.dim[]
        label_len = u32()           # includes the NUL
        off += label_len
        u32(), u32()                # size, stride
    u32()                           # layout.data_offset
    if u32() == 0:                  # len(data)
        return None
    off = 4 + ((off - 4 + 7) & ~7)
    return struct.unpack_from(endian + "d", cdr, off)[0]


# --- QoS as rosbag2 writes it ---------------------------------------------------------------

INFINITE = {"sec": 9223372036, "nsec": 854775807}


def qos_dict(history: str, depth: int, reliability: str, durability: str,
             deadline_ns: int | None = None, lifespan_ns: int | None = None,
             liveliness: str = "automatic", lease_ns: int | None = None) -> dict:
    """One offered_qos_profiles entry in rosbag2's (Jazzy) YAML form; None durations are infinite."""

    def duration(ns):
        return dict(INFINITE) if ns is None else {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}

    return {"history": history, "depth": depth, "reliability": reliability,
            "durability": durability, "deadline": duration(deadline_ns),
            "lifespan": duration(lifespan_ns), "liveliness": liveliness,
            "liveliness_lease_duration": duration(lease_ns),
            "avoid_ros_namespace_conventions": False}


def contract_qos_dict(spec: QosSpec) -> dict:
    """The QoS the contract's publishers offer, for when the publishers cannot be asked."""
    return qos_dict("keep_last", spec.depth, "reliable" if spec.reliable else "best_effort",
                    "transient_local" if spec.transient_local else "volatile")


# --- writing --------------------------------------------------------------------------------

@dataclass
class TopicLog:
    """What the recording knows of one topic: type, offered QoS, schema text, channel and count."""

    name: str
    msg_type: str
    offered_qos: list[dict]
    definition: str
    channel_id: int | None = None
    count: int = 0


class _RecordStream:
    """What the MCAP writer writes into: held in memory until `commit` writes it out. The writer
    only emits whole records (a finished chunk and its indexes) between commits, so the file
    on disk always ends at a record boundary, `on_disk` bytes long, whatever a write error cuts."""

    def __init__(self, path: Path):
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self.pending = bytearray()
        self.on_disk = 0

    def write(self, data) -> int:
        self.pending += data
        return len(data)

    def tell(self) -> int:
        return self.on_disk + len(self.pending)

    def flush(self) -> None:
        pass

    def commit(self) -> bool:
        """Write what is pending; True if anything was. An OSError leaves `on_disk` as it was."""
        if not self.pending:
            return False
        data = bytes(self.pending)
        view = memoryview(data)
        while view:
            view = view[os.write(self.fd, view):]
        self.on_disk += len(data)
        self.pending.clear()
        return True


# A data section end and a footer without summary: a valid MCAP, read by a linear scan.
def _plain_end() -> bytes:
    from mcap.data_stream import RecordBuilder
    from mcap.records import DataEnd, Footer

    builder = RecordBuilder()
    DataEnd(data_section_crc=0).write(builder)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(builder)
    return builder.end() + b"\x89MCAP0\r\n"


RESERVE_BYTES = 64 * 1024  # kept free beside a recording, so a full disk still lets it close


class McapRecorder:
    """Write raw CDR messages of contract topics into an MCAP file; `close` writes metadata.yaml.

    Each finished chunk is written out at once, so a killed recorder loses only the chunk it was
    filling. A write error (a full disk) closes the file at its last complete chunk, using the
    space a reserve file beside it held, writes metadata.yaml for what it keeps, and raises a
    RecordingError saying so; nothing is left half-written.
    """

    def __init__(self, path: Path, chunk_size: int = CHUNK_SIZE):
        self.path = Path(path)
        self._reserve = self.path.with_name(f".{self.path.name}.reserve")
        self._schemas: dict[tuple[str, str], int] = {}
        self.topics: dict[str, TopicLog] = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.closed = False
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._stream = _RecordStream(self.path)
            _reserve_space(self._reserve)
            self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
            self._writer.start(profile=PROFILE, library=LIBRARY)
            self._stream.commit()
        except OSError as err:  # leave nothing behind: not the reserve, not an empty file
            self._reserve.unlink(missing_ok=True)
            if hasattr(self, "_stream"):
                os.close(self._stream.fd)
                self.path.unlink(missing_ok=True)
            raise RecordingWriteError(f"{self.path}: cannot start the recording ({err.strerror})",
                                      err.strerror) from None
        self._kept = self._snapshot()  # what the file on disk holds, for closing after an error

    def declare(self, topic: str, msg_type: str, offered_qos: list[dict],
                schema_text: str | None = None) -> None:
        """Announce a subscribed topic (listed in metadata.yaml even if no message comes).

        The schema is the full definition of `msg_type` unless `schema_text` (a copied file's) is given.
        """
        self.topics[topic] = TopicLog(topic, msg_type, offered_qos, schema_text or definition(msg_type))

    def add(self, topic: str, data: bytes, log_time_ns: int,
            offered_qos: list[dict] | None = None) -> int | None:
        """Append one message, return its stamp [ns]; its channel is created at the topic's first."""
        if self.closed:
            raise RecordingError(f"{self.path}: the recording is closed")
        log = self.topics[topic]
        if log.channel_id is None:
            if offered_qos:
                log.offered_qos = offered_qos
            log.channel_id = self._writer.register_channel(
                topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=self._schema_id(log),
                metadata={"offered_qos_profiles": yaml.safe_dump(log.offered_qos, sort_keys=False)})
        stamp = stamp_ns(log.msg_type, data)
        self._writer.add_message(channel_id=log.channel_id, log_time=log_time_ns, data=data,
                                 publish_time=log_time_ns if stamp is None else stamp,
                                 sequence=log.count)
        log.count += 1
        self.start_ns = log_time_ns if self.start_ns is None else min(self.start_ns, log_time_ns)
        self.end_ns = log_time_ns if self.end_ns is None else max(self.end_ns, log_time_ns)
        try:
            if self._stream.commit():  # a chunk went out, this message the last in it
                self._kept = self._snapshot()
        except OSError as err:
            self._close_at_last_chunk(err)
        return stamp

    def _snapshot(self) -> tuple[dict[str, int], int | None, int | None]:
        return {t: log.count for t, log in self.topics.items()}, self.start_ns, self.end_ns

    def _schema_id(self, log: TopicLog) -> int:
        key = (log.msg_type, log.definition)
        if key not in self._schemas:
            self._schemas[key] = self._writer.register_schema(
                name=log.msg_type, encoding=SCHEMA_ENCODING, data=log.definition.encode())
        return self._schemas[key]

    def counts(self) -> dict[str, int]:
        return {t.name: t.count for t in self.topics.values()}

    def close(self, metadata: bool = True) -> None:
        """Finish the file (summary, footer), then write metadata.yaml beside it. Idempotent."""
        if self.closed:
            return
        self._reserve.unlink(missing_ok=True)  # its space is for the summary now
        try:
            self._writer.flush()  # the open chunk first: kept even if the summary does not fit
            if self._stream.commit():
                self._kept = self._snapshot()
            self._writer.finish()
            self._stream.commit()
            os.fsync(self._stream.fd)
        except OSError as err:
            self._close_at_last_chunk(err, metadata)
        self.closed = True
        os.close(self._stream.fd)
        if metadata:
            self._write_metadata()

    def _close_at_last_chunk(self, err: OSError, metadata: bool = True) -> None:
        """Cut the file back to its last whole record, end it there, write metadata.yaml for what
        it holds, and raise a RecordingError naming the file, the cause and what was kept."""
        self.closed = True
        received = sum(self.counts().values())
        counts, self.start_ns, self.end_ns = self._kept
        for topic, log in self.topics.items():
            log.count = counts.get(topic, 0)
        self._reserve.unlink(missing_ok=True)
        fd, end = self._stream.fd, self._stream.on_disk
        problems = []
        try:
            os.ftruncate(fd, end)
            os.pwrite(fd, _plain_end(), end)
            os.fsync(fd)
        except OSError as again:
            problems.append(f"its end could not be written ({again.strerror}): recover it with "
                            f"python -m ewh_control.recording.bag recover {self.path} OUT.mcap")
        finally:
            os.close(fd)
        if metadata:
            try:
                self._write_metadata()
            except OSError as again:
                problems.append(f"{METADATA_FILE} could not be written ({again.strerror})")
        kept = sum(counts.values())
        raise RecordingWriteError(
            f"{self.path}: cannot write ({err.strerror}); the recording is closed at its last complete "
            f"chunk with {kept} of the {received} messages received"
            + "".join(f"; {p}" for p in problems), err.strerror) from None

    def _write_metadata(self) -> None:
        write_metadata(self.path, list(self.topics.values()), self.start_ns, self.end_ns)


def _reserve_space(path: Path) -> None:
    """A file holding RESERVE_BYTES of disk, freed when the recording closes."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, bytes(RESERVE_BYTES))  # written, not sparse: the blocks are taken now
        os.fsync(fd)
    except OSError:
        os.close(fd)
        path.unlink(missing_ok=True)
        raise
    os.close(fd)


def bag_metadata(mcap_name: str, topics: list[TopicLog], start_ns: int | None,
                 end_ns: int | None) -> dict:
    """rosbag2's metadata.yaml content for a one-file MCAP bag."""
    start = start_ns or 0
    duration = (end_ns - start_ns) if start_ns is not None else 0
    total = sum(t.count for t in topics)
    return {"rosbag2_bagfile_information": {
        "version": BAG_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": total,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.msg_type,
                                "serialization_format": MESSAGE_ENCODING,
                                "offered_qos_profiles": t.offered_qos},
             "message_count": t.count} for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [mcap_name],
        "files": [{"path": mcap_name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration}, "message_count": total}],
        "custom_data": {},
        "ros_distro": "jazzy",
    }}


def write_metadata(mcap_path: Path, topics: list[TopicLog], start_ns, end_ns) -> Path:
    path = mcap_path.parent / METADATA_FILE
    write_atomically(path, yaml.safe_dump(
        bag_metadata(mcap_path.name, topics, start_ns, end_ns), sort_keys=False))
    return path


def read_metadata(folder: Path) -> dict:
    """The bag info of a recording folder, or a RecordingError saying what is wrong."""
    path = Path(folder) / METADATA_FILE
    try:
        info = yaml.safe_load(path.read_text())["rosbag2_bagfile_information"]
    except FileNotFoundError:
        raise RecordingError(f"{path}: missing (was the recorder killed? recover the .mcap)") from None
    except (yaml.YAMLError, TypeError, KeyError) as err:
        raise RecordingError(f"{path}: not a rosbag2 metadata file ({err})") from None
    return info
