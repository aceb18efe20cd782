"""Reading a recording as contract values: its namespace, messages, steps and gaps.

Readers find the recording's namespace (or take one, for a recording of several loops) and speak
the contract's names (`ewh/power`); a message that cannot be used carries the reason instead of
its value, and an older recording's missing fields are NaN with a note (bag.EARLIER_FIELDS).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from ewh_control.recording.bag import CONTRACT_TOPICS, EARLIER_FIELDS, MESSAGE_ENCODING, RECORD_BY_TOPIC, RecordingError
from msg_schemas.contract import CLOCK, namespace_of, resolve, split_name


@dataclass(frozen=True)
class Logged:
    """One message of a recording as contract values, or the reason it cannot be used.

    `value` is a record's field dict, or /clock's time in seconds; None when `problem` is set.
    `note` says which fields an older recording's record lacks (NaN in `value`, see EARLIER_FIELDS).
    """

    topic: str
    log_time_ns: int
    publish_time_ns: int
    value: dict | float | None
    problem: str | None = None
    note: str | None = None

    def where(self) -> str:
        return f"{self.topic} at log time {self.log_time_ns} ns"


def _check_mcap(path: Path) -> None:
    """Refuse a file that is not MCAP, or not complete, with what to do about it."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(8)
            f.seek(max(0, size - 8))
            tail = f.read(8)
    except OSError as err:
        raise RecordingError(f"{path}: cannot read ({err.strerror})") from None
    magic = b"\x89MCAP0\r\n"
    if head != magic:
        raise RecordingError(f"{path}: not an MCAP file (no MCAP magic at the start)")
    if tail != magic or size < 2 * len(magic):
        raise RecordingError(
            f"{path}: truncated MCAP file (no footer: the recorder was killed or the copy is "
            f"incomplete); rebuild it with: python -m ewh_control.recording.recover {path} OUT.mcap")


def _label(decoded) -> str:
    dims = decoded.layout.dim
    return dims[0].label if len(dims) == 1 else f"<{len(dims)} layout dimensions>"


def is_earlier(topic: str, decoded) -> bool:
    """A record as an older recording holds it, with fewer fields (EARLIER_FIELDS)."""
    return topic in EARLIER_FIELDS and _label(decoded) == ",".join(EARLIER_FIELDS[topic][0])


def record_values(topic: str, decoded) -> dict | float:
    """Contract values of a decoded (mcap_ros2) message; RecordingError if it is another schema.
    A record of an older recording (EARLIER_FIELDS) gets the fields it lacks as NaN."""
    if topic == CLOCK.topic:
        return decoded.clock.sec + decoded.clock.nanosec * 1e-9
    record = RECORD_BY_TOPIC[topic]
    fields = EARLIER_FIELDS[topic][0] if is_earlier(topic, decoded) else record.fields
    label = _label(decoded)
    if label != ",".join(fields):
        raise RecordingError(f"fields '{label}', expected '{record.label}'")
    if len(decoded.data) != len(fields):
        raise RecordingError(f"{len(decoded.data)} values, expected {len(fields)}")
    values = dict.fromkeys(record.fields, math.nan)
    values.update(zip(fields, (float(v) for v in decoded.data)))
    if not math.isfinite(values["stamp_s"]):
        raise RecordingError(f"stamp_s is not finite ({values['stamp_s']})")
    return values


def missing_fields_note(topic: str) -> str:
    """What an older recording's `topic` lacks and since when, for the reader to say once."""
    earlier, since = EARLIER_FIELDS[topic]
    missing = [f for f in RECORD_BY_TOPIC[topic].fields if f not in earlier]
    return (f"{topic}: recorded before {since}, without {', '.join(missing)} "
            f"(read as unknown, NaN)")


def contract_name(full: str) -> tuple[str, str] | None:
    """(namespace, contract topic) of a recorded channel name; a bare contract name (a file
    written without a namespace) is in "/"; None for a topic outside the contract."""
    if full in CONTRACT_TOPICS:
        return "/", full
    return split_name(full, CONTRACT_TOPICS)


def namespaces_in(path: Path) -> list[str]:
    """The namespaces whose contract topics a finished recording holds, sorted."""
    return sorted({found[0] for t in channels_found(path) if (found := contract_name(t))})


def recording_namespace(path: Path, namespace: str | None = None) -> str:
    """The namespace of the loop to read: `namespace` if given (it must be in the file), else the
    file's only one ("/" for a file without contract topics); RecordingError for a file of
    several loops without a choice, naming them."""
    found = namespaces_in(path)
    if namespace is not None:
        try:
            ns = namespace_of(namespace)
        except ValueError as err:
            raise RecordingError(str(err)) from None
        if found and ns not in found:
            raise RecordingError(f"{path}: no contract topics in namespace {ns}; it holds "
                                 f"namespace(s) {', '.join(found)}")
        return ns
    if len(found) > 1:
        raise RecordingError(f"{path}: holds the loops of namespaces {', '.join(found)}; choose "
                             "one (--namespace NS)")
    return found[0] if found else "/"


def read_log(path: Path, topics: Iterable[str] | None = None,
             namespace: str | None = None) -> Iterator[Logged]:
    """Messages of one loop of a finished recording in log-time order, each checked against the
    contract; `topics` and each Logged's topic are contract names (`ewh/power`), the loop's
    namespace is the file's or `namespace` (see recording_namespace).

    A message on a topic outside the contract, of the wrong schema, or that fails to decode is
    yielded with `problem` set (the caller warns and skips it); another namespace's contract
    topics are another loop's, not read. An unreadable file raises.
    """
    path = Path(path)
    _check_mcap(path)  # now, not at the first next(): a bad file is refused before any work
    ns = recording_namespace(path, namespace)
    return _iter_log(path, ns, None if topics is None else set(topics))


def _iter_log(path: Path, ns: str, wanted: set[str] | None) -> Iterator[Logged]:
    factory = DecoderFactory()
    decoders: dict[int, object] = {}
    names = None if wanted is None else {n for t in wanted for n in (t, resolve(t, ns))}
    with open(path, "rb") as f:
        messages = make_reader(f, validate_crcs=True).iter_messages(topics=names, log_time_order=True)
        for schema, channel, message in _library_errors_named(path, messages):
            found = contract_name(channel.topic)
            if found is not None and found[0] != ns:
                continue
            yield _logged(schema, channel, message, factory, decoders, found and found[1])


def _library_errors_named(path: Path, messages: Iterator) -> Iterator:
    """Re-raise whatever the mcap reader (or its decompressor) fails with as a RecordingError."""
    while True:
        try:
            item = next(messages)
        except StopIteration:
            return
        except Exception as err:  # McapError, struct.error, zstd/lz4 errors, EOFError ...
            raise RecordingError(f"{path}: corrupted MCAP file ({type(err).__name__}: {err})") from None
        yield item


def _logged(schema, channel, message, factory, decoders, topic: str | None) -> Logged:
    def bad(problem: str) -> Logged:
        return Logged(topic or channel.topic, message.log_time, message.publish_time, None, problem)

    spec = CONTRACT_TOPICS.get(topic)
    if spec is None:
        return bad("topic is not in the contract")
    got = schema.name if schema is not None else "<no schema>"
    if got != spec.msg_type or channel.message_encoding != MESSAGE_ENCODING:
        return bad(f"schema {got} ({channel.message_encoding}), expected {spec.msg_type} "
                   f"({MESSAGE_ENCODING})")
    try:
        if channel.schema_id not in decoders:
            decoders[channel.schema_id] = factory.decoder_for(channel.message_encoding, schema)
        decoded = decoders[channel.schema_id](message.data)
        value = record_values(topic, decoded)
    except RecordingError as err:
        return bad(str(err))
    except Exception as err:  # mcap_ros2 raises assorted errors on malformed CDR or schemas
        return bad(f"cannot decode ({type(err).__name__}: {err})")
    note = missing_fields_note(topic) if is_earlier(topic, decoded) else None
    return Logged(topic, message.log_time, message.publish_time, value, note=note)


def channels_found(path: Path) -> dict[str, tuple[str, int]]:
    """topic -> (schema name, message count) of a finished recording, to say what a file holds
    when it holds nothing usable."""
    found: dict[str, list] = {}
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
            if summary is not None:
                counts = summary.statistics.channel_message_counts if summary.statistics else {}
                for cid, channel in summary.channels.items():
                    schema = summary.schemas.get(channel.schema_id)
                    entry = found.setdefault(channel.topic, [schema.name if schema else "<no schema>", 0])
                    entry[1] += counts.get(cid, 0)
                return {t: (name, n) for t, (name, n) in found.items()}
            f.seek(0)
            messages = make_reader(f).iter_messages()
            for schema, channel, _ in _library_errors_named(path, messages):
                found.setdefault(channel.topic, [schema.name if schema else "<no schema>", 0])[1] += 1
    except OSError as err:
        raise RecordingError(f"{path}: cannot read ({err.strerror})") from None
    except RecordingError:
        raise
    except Exception as err:  # McapError and friends from a damaged summary section
        raise RecordingError(f"{path}: corrupted MCAP file ({type(err).__name__}: {err})") from None
    return {t: (name, n) for t, (name, n) in found.items()}


def describe_contents(path: Path, wanted: Iterable) -> str:
    """'found: TOPIC (TYPE, N messages), ...; expected: TOPIC (TYPE with fields ...), ...'."""
    found = channels_found(path)
    have = "; ".join(f"{t} ({name}, {n} message{'s' * (n != 1)})" for t, (name, n) in sorted(found.items()))
    want = "; ".join(f"{r.topic} ({r.msg_type} with fields '{r.label}')" for r in wanted)
    return f"found: {have or 'no channels at all'}; expected: {want}"


def recorded_steps(path: Path, namespace: str | None = None) -> dict[str, set[int]]:
    """Distinct publish times [ns] (the steps, /clock's ticks) per contract topic of one loop
    of a finished recording (its namespace as read_log finds it), read without decoding; a
    RecordingError names an unreadable file."""
    path = Path(path)
    _check_mcap(path)
    ns = recording_namespace(path, namespace)
    steps: dict[str, set[int]] = {}
    with open(path, "rb") as f:
        messages = make_reader(f, validate_crcs=True).iter_messages(log_time_order=False)
        for _, channel, message in _library_errors_named(path, messages):
            found = contract_name(channel.topic)
            if found is not None and found[0] == ns:
                steps.setdefault(found[1], set()).add(message.publish_time)
    return steps


def step_gaps(stamps: Iterable[float], step_s: float) -> list[tuple[float, int]]:
    """(stamp after which steps are missing, how many) for a sorted stamp sequence."""
    gaps, previous = [], None
    for stamp in stamps:
        if previous is not None and stamp - previous > step_s:
            gaps.append((previous, round((stamp - previous) / step_s) - 1))
        previous = stamp
    return gaps


def describe_gaps(topic: str, gaps: list[tuple[float, int]], step_s: float) -> str:
    missing = sum(n for _, n in gaps)
    first = ", ".join(f"{n} after stamp {s:.0f}" for s, n in gaps[:3])
    more = f" and {len(gaps) - 3} more gap(s)" if len(gaps) > 3 else ""
    return f"{topic}: {missing} step(s) of {step_s:.0f} s missing ({first}{more})"
