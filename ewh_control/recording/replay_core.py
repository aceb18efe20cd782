"""What the replay decides, without ROS: when each recorded message is due, what is skipped and
said, and the recorded household inputs as a house to drive a live loop with.

The node (ewh_control.launch.replay) publishes what `ReplaySchedule.due` returns and says
when a message went out (`sent`); times are arguments (`mono_s`: a monotonic clock).
"""

from __future__ import annotations

import argparse
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from ewh_control.recording.bag import RecordingError
from ewh_control.recording.bag_reader import Logged, describe_contents, describe_gaps, read_log, step_gaps
from ewh_sim.household import HouseholdData
from msg_schemas.contract import HOUSEHOLD

BATCH = 200  # messages per tick with --fast, so other nodes on the executor get turns
MAX_WARNINGS = 20  # skipped messages named one by one; the rest are counted


class ReplaySchedule:
    """Recorded messages in recorded order, each due at its recorded (receive) time after the
    start, scaled by `rate`, or at once with `fast` (at most `batch` a call). The replay starts
    when someone listens, or `wait_s` after `mono_s` anyway."""

    def __init__(self, messages: Iterator[Logged], mono_s: float, rate: float = 1.0, fast: bool = False,
                 wait_s: float = 5.0, batch: int = BATCH):
        if not (rate > 0):
            raise ValueError(f"rate must be > 0, got {rate}")
        self.messages, self.rate, self.fast, self.batch = messages, rate, fast, batch
        self.start_by = mono_s + wait_s
        self.t0 = self.first_ns = None
        self.pending: Logged | None = None
        self.published, self.skipped = Counter(), Counter()
        self.noted: set[str] = set()   # topics whose older records were said to lack fields
        self.finished = False
        self.error: str | None = None   # the recording broke off (a corrupted chunk)

    def due(self, mono_s: float, listening: Callable[[], bool]) -> list[tuple[str, object]]:
        """("publish", Logged) and ("warning", text) actions of this call, in recorded order."""
        if self.finished:
            return []
        if self.t0 is None:
            if mono_s < self.start_by and not listening():
                return []
            self.t0 = mono_s
        out = []
        for _ in range(self.batch):
            if self.pending is None:
                try:
                    self.pending = next(self.messages, None)
                except RecordingError as err:
                    self.error, self.pending = str(err), None
                if self.pending is None:
                    self.finished = True
                    return out
                if self.first_ns is None:
                    self.first_ns = self.pending.log_time_ns
            m = self.pending
            if not self.fast and mono_s < self.t0 + (m.log_time_ns - self.first_ns) / 1e9 / self.rate:
                return out
            self.pending = None
            if m.problem:
                self.skipped[m.topic] += 1
                if sum(self.skipped.values()) <= MAX_WARNINGS:
                    out.append(("warning", f"skipping {m.where()}: {m.problem}"))
            else:
                if m.note and m.topic not in self.noted:
                    self.noted.add(m.topic)
                    out.append(("warning", f"{m.note}; replayed so"))
                out.append(("publish", m))
        return out

    def sent(self, topic: str) -> None:
        self.published[topic] += 1

    def report(self) -> str:
        out = (f"replayed {sum(self.published.values())} messages: "
               + ", ".join(f"{t} {n}" for t, n in sorted(self.published.items())))
        if self.skipped:
            out += (f"; skipped {sum(self.skipped.values())}: "
                    + ", ".join(f"{t} {n}" for t, n in sorted(self.skipped.items())))
        return out


def household_inputs(path: Path, warn=print, namespace: str | None = None) -> dict[float, dict]:
    """The recorded household inputs by stamp (first of each); skipped messages are warned about."""
    inputs: dict[float, dict] = {}
    for m in read_log(path, [HOUSEHOLD.topic], namespace):
        if m.problem:
            warn(f"skipping {m.where()}: {m.problem}")
            continue
        if m.note and not inputs:
            warn(m.note)
        inputs.setdefault(m.value["stamp_s"], m.value)
    if not inputs:
        raise RecordingError(f"{path}: no usable {HOUSEHOLD.topic} messages; "
                             f"{describe_contents(path, (HOUSEHOLD,))}")
    return inputs


def recorded_house(path: Path, inputs: dict[float, dict]) -> HouseholdData:
    """The household of a recording's inputs, refused by name when steps are missing."""
    stamps = sorted(inputs)
    step_s = float(np.median(np.diff(stamps))) if len(stamps) > 1 else 900.0
    gaps = step_gaps(stamps, step_s)
    if gaps:
        raise RecordingError(f"{path}: cannot drive the loop: " + describe_gaps(HOUSEHOLD.topic, gaps, step_s))
    return HouseholdData(name=f"log {path.name}", start_s=stamps[0], step_s=step_s,
                         **{f: [inputs[s][f] for s in stamps] for f in ("pv_w", "load_w", "draw_l")})


def parse_args(argv=None, description: str = ""):
    p = argparse.ArgumentParser(prog="replay", description=description,
                                epilog="With --inputs-only, further options go to simulate "
                                       "(see python -m ewh_control.launch --help). As a node, "
                                       "`replay --ros-args -p recording:=RUN.mcap` plays a run's "
                                       "household inputs; `replay --ros-args --help` lists its "
                                       "parameters.")
    p.add_argument("mcap", type=Path, help="a recording (.mcap) of a run")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--rate", type=float, default=1.0, help="speed factor on the recorded timing")
    pace.add_argument("--fast", action="store_true", help="as fast as possible, in recorded order")
    p.add_argument("--topics", help="comma-separated subset of the contract topics to replay")
    p.add_argument("--wait", type=float, default=5.0,
                   help="wall seconds to wait for a subscriber before playing anyway (default 5)")
    p.add_argument("--recorded-namespace", metavar="NS",
                   help="the loop to replay, for a recording of several namespaced loops")
    p.add_argument("--inputs-only", action="store_true",
                   help="drive a live simulation with the recorded household inputs")
    args, rest = p.parse_known_args(argv)
    if rest and not args.inputs_only:
        p.error(f"unrecognized arguments: {' '.join(rest)}")
    if args.rate <= 0:
        p.error(f"--rate must be > 0, got {args.rate}")
    return args, rest
