"""Controller state that survives restarts: named numpy arrays + JSON metadata in one file.

Layout: a magic line, the SHA-256 of the payload in hex, a newline, then the payload (an
uncompressed np.savez archive; the metadata travels as the JSON bytes of array `__meta__`).
`save` writes a temporary file in the same directory, fsyncs it and os.replace()s it over the old
one, so a crash (or SIGKILL) at any moment leaves either the old or the new state, never a mix;
`load` checks the magic and checksum and raises StateFileError naming the file on any damage.
Arrays load with allow_pickle=False: a state file cannot run code.

One process at a time uses a state file: `lock` takes an exclusive flock on `<file>.lock` beside
it (not on the file itself, which every save replaces) and refuses a second user, naming the file
and the process that holds it. The kernel drops the lock when its holder exits, however it exits.
"""

from __future__ import annotations

import fcntl
import hashlib
import io
import json
import os
from pathlib import Path

import numpy as np

from ewh_control.atomic import write_atomically

MAGIC = b"EWHSTATE1\n"
_META = "__meta__"


class StateFileError(ValueError):
    """A state file that is missing a part, damaged or of another format."""


class StateLock:
    """An exclusive lock on a state file, held until `release` (or the process ends)."""

    def __init__(self, fd: int, path: Path):
        self.fd, self.path = fd, path

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing the descriptor drops the flock
            self.fd = None


def lock(path) -> StateLock:
    """Lock state file `path` (symlinks and relative paths resolved) for this process; a
    StateFileError naming the file and its holder if another process has it."""
    path = Path(path).resolve()
    lock_path = path.with_name(path.name + ".lock")
    try:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as err:
        raise StateFileError(f"{path}: cannot create its lock file {lock_path} ({err.strerror})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
        os.close(fd)
        raise StateFileError(f"{path}: in use by another agent (process {holder}, lock {lock_path}); "
                             "two agents must not share a state file: give each its own") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)  # who holds it, for the message above
    return StateLock(fd, lock_path)


def save(path, arrays: dict[str, np.ndarray], meta: dict | None = None) -> None:
    """Atomically replace `path` with `arrays` (name -> array) and JSON-serialisable `meta`."""
    path = Path(path)
    if _META in arrays:
        raise ValueError(f"array name {_META!r} is reserved for the metadata")
    buffer = io.BytesIO()
    meta_bytes = np.frombuffer(json.dumps(meta or {}, sort_keys=True).encode(), dtype=np.uint8)
    np.savez(buffer, **{name: np.asarray(a) for name, a in arrays.items()}, **{_META: meta_bytes})
    payload = buffer.getvalue()
    digest = hashlib.sha256(payload).hexdigest().encode()
    write_atomically(path, MAGIC + digest + b"\n" + payload)


def load(path) -> tuple[dict[str, np.ndarray], dict]:
    """(arrays, meta) from a file written by `save`; StateFileError if it is damaged."""
    path = Path(path)
    data = path.read_bytes()
    if not data.startswith(MAGIC):
        raise StateFileError(f"{path}: not an ewh_control state file (bad magic)")
    header_end = len(MAGIC) + 64
    digest, payload = data[len(MAGIC):header_end], data[header_end + 1:]
    if data[header_end:header_end + 1] != b"\n" or hashlib.sha256(payload).hexdigest().encode() != digest:
        raise StateFileError(f"{path}: checksum mismatch, the file is truncated or corrupted")
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
        meta = json.loads(arrays.pop(_META).tobytes().decode())
    except (ValueError, KeyError, OSError) as err:
        raise StateFileError(f"{path}: unreadable payload ({err})") from None
    return arrays, meta
