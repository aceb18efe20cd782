"""Rebuild a valid MCAP from a killed recorder's file: every message of every complete chunk.

    python -m ewh_control.recording.recover BROKEN.mcap OUT.mcap
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from collections import Counter
from pathlib import Path

import yaml
from mcap.reader import NonSeekingReader

from ewh_control.recording.bag import METADATA_FILE, McapRecorder, RecordingError, RecordingWriteError, write_metadata
from ewh_control.recording.bag_reader import _library_errors_named
from msg_schemas.definitions import SCHEMA_ENCODING


def recover(broken: Path, out: Path) -> tuple[Counter, str | None]:
    """Copy every message of every complete chunk of `broken` into a valid MCAP `out`.

    Returns the messages saved per topic and why reading stopped (None if the file was whole).
    `out` is written under a temporary name and renamed at the end, so it is not opened before
    `broken` is read, and a failed recovery leaves no half file. metadata.yaml is written beside
    `out` unless one is already there.
    """
    broken, out = Path(broken), Path(out)
    try:
        f = open(broken, "rb")
    except OSError as err:
        raise RecordingError(f"{broken}: cannot read ({err.strerror})") from None
    with f:
        _refuse_same_file(f, broken, out)
        if f.read(8) != b"\x89MCAP0\r\n":
            raise RecordingError(f"{broken}: not an MCAP file (no MCAP magic at the start)")
        f.seek(0)
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
            os.close(fd)
        except OSError as err:
            raise RecordingError(f"{out}: cannot write ({err.strerror})") from None
        try:
            counts, stopped, recorder = _copy_complete_chunks(f, broken, Path(tmp))
            os.chmod(tmp, 0o644)
            os.replace(tmp, out)
        except (OSError, RecordingWriteError) as err:
            raise RecordingError(f"{out}: cannot write ({err.strerror}); nothing was written") from None
        finally:
            Path(tmp).unlink(missing_ok=True)
    if not (out.parent / METADATA_FILE).exists():
        write_metadata(out, list(recorder.topics.values()), recorder.start_ns, recorder.end_ns)
    return counts, stopped


def _refuse_same_file(f, broken: Path, out: Path) -> None:
    """`out` must not be `broken` under any name (symlink, hard link, other path): compare the
    files (device and inode), not the paths."""
    try:
        same = os.path.samestat(os.fstat(f.fileno()), os.stat(out))
    except (FileNotFoundError, NotADirectoryError):  # no such file: nothing to overwrite
        return
    except OSError as err:
        raise RecordingError(f"{out}: cannot check it ({err.strerror})") from None
    if same:
        raise RecordingError(f"{out}: is the same file as {broken} (a link or another path to it); "
                             "recover into another file, not over the broken one")


def _copy_complete_chunks(f, broken: Path, tmp: Path) -> tuple[Counter, str | None, McapRecorder]:
    counts: Counter = Counter()
    stopped = None
    recorder = McapRecorder(tmp)
    channels: dict[int, str] = {}
    try:
        messages = NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False)
        try:
            for schema, channel, message in _library_errors_named(broken, messages):
                if channel.id not in channels:
                    channels[channel.id] = channel.topic
                    qos = yaml.safe_load(channel.metadata.get("offered_qos_profiles", "[]")) or []
                    if schema is None or schema.encoding != SCHEMA_ENCODING:
                        raise RecordingError(f"{broken}: channel {channel.topic} has no ros2msg schema")
                    recorder.declare(channel.topic, schema.name, qos, schema.data.decode())
                recorder.add(channel.topic, message.data, message.log_time)
                counts[channel.topic] += 1
        except RecordingWriteError:
            raise
        except RecordingError as err:
            stopped = str(err)
    finally:
        recorder.close(metadata=False)
    return counts, stopped, recorder


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m ewh_control.recording.recover",
                                description="Rebuild a valid MCAP from a killed recorder's file.")
    p.add_argument("broken", type=Path, help="the killed recorder's MCAP (no footer)")
    p.add_argument("out", type=Path, help="the valid MCAP to write (metadata.yaml beside it)")
    args = p.parse_args(argv)
    try:
        counts, stopped = recover(args.broken, args.out)
    except RecordingError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    total = sum(counts.values())
    print(f"recovered {total} messages into {args.out}: "
          + (", ".join(f"{t} {n}" for t, n in sorted(counts.items())) or "none"))
    if stopped:
        print(f"the last, incomplete part was dropped ({stopped})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
