"""Collector node: records every record of a run into a Trace, for the launcher's summary and tests.

A step is complete with its household inputs, state and power, its command unless the plant's
backup decided it (the power record says so: a gone agent sends none), and the tariff monitor's
summary after it. `leading_steps` (the progress bar's count, and what an interrupted run's summary
covers) is how many steps from the first one are complete.
The collector is off the loop's critical path: it takes what has arrived in batches
(rosnode.PolledRecords), not a wake-up per record, so it spends less of the machine the loop
runs on. Its wall times are when DDS received the records, so batching does not shift them.
"""

from __future__ import annotations

from rclpy.node import Node

from ewh_control.scoring.summary import Trace
from msg_schemas.contract import EWH_COMMAND, EWH_POWER, EWH_STATE, HOUSEHOLD, TARIFF
from msg_schemas.lockstep import StepTally, step_index
from msg_schemas.rosnode import PolledRecords

STEP_RECORDS = (HOUSEHOLD, EWH_STATE, EWH_COMMAND, EWH_POWER)


class Collector(Node):
    """Fill a Trace of `n_steps` steps from the wire; done once every step and its tariff are in."""

    def __init__(self, start_s: float, step_s: float, n_steps: int, **kwargs):
        super().__init__("run_collector", **kwargs)
        self.start_s, self.step_s, self.n_steps = start_s, step_s, n_steps
        self.trace = Trace.empty(n_steps)
        self.tally = StepTally(r.topic for r in STEP_RECORDS)
        self.seen = self.tally.seen   # topic -> step indices
        self.tariff_last: dict | None = None
        self.tariff_seen: set[int] = set()  # steps the tariff monitor has summed up
        self.first_wall = self.last_wall = None  # epoch s: the first record, the last tariff received
        self._leading = 0  # steps 0.. complete so far (advanced by leading_steps)
        self.records = PolledRecords(self)
        for r in STEP_RECORDS:
            self.records.add(r, lambda v, received_ns, r=r: self.on_record(r, v, received_ns))
        self.records.add(TARIFF, self.on_tariff)

    def step_index(self, stamp_s: float) -> int | None:
        return step_index(stamp_s, self.start_s, self.step_s, self.n_steps)

    def on_record(self, record, values: dict, received_ns: int) -> None:
        k = self.step_index(values["stamp_s"])
        if k is None:
            return
        if self.first_wall is None or received_ns * 1e-9 < self.first_wall:
            self.first_wall = received_ns * 1e-9
        self.trace.set_step(k, values)
        self.tally.add(record.topic, k, values.get("decided_by"))

    def on_tariff(self, values: dict, received_ns: int) -> None:
        k = self.step_index(values["stamp_s"])
        if k is None:
            return
        self.tariff_seen.add(k)
        if k == self.n_steps - 1:
            self.tariff_last = values
            self.last_wall = received_ns * 1e-9

    def destroy_node(self) -> None:
        self.records.destroy()
        super().destroy_node()

    def counts(self) -> str:
        """Steps seen per topic, for error messages."""
        return ", ".join(f"{topic} {len(steps)}" for topic, steps in self.seen.items())

    @property
    def complete_steps(self) -> int:
        """Steps every record topic holds, counted per topic (a gap anywhere still counts the rest)."""
        return self.tally.complete()

    def leading_steps(self) -> int:
        """How many steps from the first one are complete, their tariff summary included: the
        part of a run that ran, all of it published. Incremental: each call only looks on from
        the last complete step."""
        command = self.seen[EWH_COMMAND.topic]
        others = [s for t, s in self.seen.items() if t != EWH_COMMAND.topic] + [self.tariff_seen]
        k = self._leading
        while k < self.n_steps and all(k in s for s in others) and (k in command or k in self.tally.backup):
            k += 1
        self._leading = k
        return k

    @property
    def done(self) -> bool:
        return self.leading_steps() == self.n_steps

    @property
    def wall_s(self) -> float:
        """Wall time from the first record to the last step's tariff."""
        return self.last_wall - self.first_wall
