"""Offline analysis of a recorded run, from its MCAP alone: the run summary and a plot of a window.

    python -m ewh_control.recording.analyze RUN.mcap [--json FILE] [--plot START END --out FILE.png]
        [--namespace NS]   # which loop, for a recording of several namespaced loops

The tariff is recomputed with tariff_monitor.tariff.TariffMeter, metering the steps in stamp
order with /household/inputs and /ewh/power paired by stamp_s, exactly as the tariff monitor
node does, so the bill equals the live one to the last bit. Missing or unreadable messages and
gaps in the steps are reported by name; they never stop the analysis of what is there. A
recording made before a record grew fields (bag.EARLIER_FIELDS: /ewh/power's u_applied and
decided_by since 2026-12-15) is analysed all the same, with a note; what the missing fields
would tell (the steps the plant's backup decided) is reported unknown (None). The plot's window
and time axis are the house's local time (Europe/Brussels) unless the window names a zone.
"""

from __future__ import annotations

import argparse
import io
import sys
from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING
from zoneinfo import ZoneInfo

import numpy as np

from ewh_control.atomic import write_atomically, write_json_atomically
from ewh_control.recording.bag import RecordingError
from ewh_control.recording.bag_reader import describe_contents, describe_gaps, read_log, step_gaps
from ewh_control.scoring.summary import Trace, format_summary, summarize
from ewh_sim.comfort import ComfortBand
from ewh_sim.load import LOCAL_TZ
from msg_schemas.contract import EWH_COMMAND, EWH_POWER, EWH_STATE, HOUSEHOLD, TARIFF
from tariff_monitor.tariff import TariffMeter, TariffParams

if TYPE_CHECKING:
    from matplotlib.figure import Figure

STEP_RECORDS = (HOUSEHOLD, EWH_STATE, EWH_COMMAND, EWH_POWER)
DEFAULT_STEP_S = 900.0


@dataclass
class RunLog:
    """The records of a recording by topic and stamp (the first message of each stamp counts)."""

    steps: dict[str, dict[float, dict]] = field(default_factory=dict)
    skipped: Counter = field(default_factory=Counter)
    warnings: list[str] = field(default_factory=list)
    notes: dict[str, str] = field(default_factory=dict)   # topic -> what its older records lack

    @classmethod
    def read(cls, path: Path, namespace: str | None = None) -> "RunLog":
        log = cls(steps={r.topic: {} for r in (*STEP_RECORDS, TARIFF)})
        first_problem: dict[str, str] = {}
        for m in read_log(path, topics=log.steps, namespace=namespace):
            if m.problem:
                log.skipped[m.topic] += 1
                first_problem.setdefault(m.topic, f"{m.where()}: {m.problem}")
                continue
            if m.note:
                log.notes.setdefault(m.topic, m.note)
            log.steps[m.topic].setdefault(m.value["stamp_s"], m.value)
        for topic, n in log.skipped.items():
            log.warnings.append(f"{topic}: {n} message(s) skipped, first {first_problem[topic]}")
        for record in STEP_RECORDS:
            if not log.steps[record.topic]:
                log.warnings.append(f"{record.topic}: no messages in the recording")
        return log

    def step_s(self) -> float:
        """The step of the recorded run: the most common stamp difference of the inputs."""
        stamps = np.array(sorted(self.steps[HOUSEHOLD.topic] or self.steps[EWH_POWER.topic]))
        if stamps.size < 2:
            return DEFAULT_STEP_S
        diffs, counts = np.unique(np.diff(stamps), return_counts=True)
        return float(diffs[np.argmax(counts)])


def metered_stamps(log: RunLog, step_s: float) -> tuple[list[float], list[str]]:
    """Stamps with both household inputs and EWH power, and warnings naming what is missing."""
    inputs, power = log.steps[HOUSEHOLD.topic], log.steps[EWH_POWER.topic]
    paired = sorted(inputs.keys() & power.keys())
    warnings = []
    for topic, have, other in ((EWH_POWER.topic, power, inputs), (HOUSEHOLD.topic, inputs, power)):
        lacking = sorted(other.keys() - have.keys())
        if lacking:
            warnings.append(f"{topic}: missing for {len(lacking)} step(s) that have the other "
                            f"record (first stamp {lacking[0]:.0f}); those steps are not metered")
    gaps = step_gaps(paired, step_s)
    if gaps:
        warnings.append("metered steps: " + describe_gaps("gap", gaps, step_s))
    return paired, warnings


def analyze(path: Path, tariff: TariffParams = TariffParams(), band: ComfortBand = ComfortBand(),
            namespace: str | None = None):
    """(summary dict, warnings, RunLog) of a recording's loop (the one in the file, or the one
    in `namespace`); the summary as the launcher prints it."""
    log = RunLog.read(path, namespace)
    step_s = log.step_s()
    stamps, warnings = metered_stamps(log, step_s)
    if not stamps:
        skipped = [w for w in log.warnings if w.startswith((f"{HOUSEHOLD.topic}: ", f"{EWH_POWER.topic}: "))
                   and "skipped" in w]
        raise RecordingError(f"{path}: nothing to meter: no step has both {HOUSEHOLD.topic} and "
                             f"{EWH_POWER.topic}; {describe_contents(path, (HOUSEHOLD, EWH_POWER))}"
                             + "".join(f"; {w}" for w in skipped))
    meter = TariffMeter(tariff, step_s=step_s)
    for stamp in stamps:  # the tariff monitor's own call sequence
        inputs, power = log.steps[HOUSEHOLD.topic][stamp], log.steps[EWH_POWER.topic][stamp]
        meter.add(stamp, power["p_ewh_w"], inputs["load_w"], inputs["pv_w"])
    n = round((stamps[-1] - stamps[0]) / step_s) + 1
    trace = Trace.empty(n)
    for record in STEP_RECORDS:
        for stamp, values in log.steps[record.topic].items():
            k = round((stamp - stamps[0]) / step_s)
            if 0 <= k < n:
                trace.set_step(k, values)
    summary = summarize(trace, meter, band, step_s)
    summary["metered_steps"] = len(stamps)
    if EWH_POWER.topic in log.notes:   # decided_by not recorded: the counts are unknown, not 0
        summary["asked_again_steps"] = summary["backup_steps"] = None
    tariff_steps = log.steps[TARIFF.topic]
    if tariff_steps:
        last = tariff_steps[max(tariff_steps)]
        summary["tariff_monitor"] = {"bill_eur": last["bill_eur"], "mmp_kw": last["mmp_kw"]}
    return summary, log.warnings + warnings, log


def parse_time(text: str, tz: ZoneInfo = LOCAL_TZ) -> float:
    """ISO 8601 date or time as UTC epoch seconds; a time without zone is the house's local time
    `tz` (Europe/Brussels, the tariff's months and every other plot and report of the project)."""
    try:
        t = datetime.fromisoformat(text)
    except ValueError:
        raise ValueError(f"not an ISO 8601 date/time: {text!r} (e.g. 2021-06-01 or "
                         "2021-06-01T12:00)") from None
    if t.tzinfo is None:
        t = t.replace(tzinfo=tz)
    return t.timestamp()


def window_figure(log: RunLog, start_s: float, end_s: float, band: ComfortBand = ComfortBand(),
                  run_name: str = "recording", tz: ZoneInfo = LOCAL_TZ) -> tuple[Figure, int]:
    """(figure, steps) of PV, load and EWH power, and the tank temperatures (comfort band dashed)
    over [start, end), on a time axis in local time `tz`, titled with `run_name` (the launcher's
    folder names carry house and controller)."""
    from matplotlib.dates import AutoDateLocator, ConciseDateFormatter  # only a plot needs them
    from matplotlib.figure import Figure

    def local(stamp_s: float) -> datetime:
        return datetime.fromtimestamp(stamp_s, tz)

    def series(record, name):
        rows = sorted((s, v[name]) for s, v in log.steps[record.topic].items() if start_s <= s < end_s)
        return [local(s) for s, _ in rows], [v for _, v in rows]

    t_in, _ = series(HOUSEHOLD, "pv_w")
    if not t_in:
        known = sorted(log.steps[HOUSEHOLD.topic])
        span = (f"{local(known[0]):%Y-%m-%d %H:%M} to {local(known[-1]):%Y-%m-%d %H:%M} local time ({tz})"
                if known else "no household inputs at all")
        raise RecordingError(f"no recorded step in the chosen window; the recording covers {span}")
    fig = Figure(figsize=(11, 6), layout="tight")
    ax_p, ax_t = fig.subplots(2, 1, sharex=True)
    for record, name, label in ((HOUSEHOLD, "pv_w", "PV"), (HOUSEHOLD, "load_w", "load"),
                                (EWH_POWER, "p_ewh_w", "EWH")):
        t, v = series(record, name)
        ax_p.step(t, np.asarray(v) / 1000.0, where="post", label=label)
    ax_p.set_ylabel("mean power per step [kW]")
    ax_p.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)  # beside, not over, the data
    ax_p.set_title(f"{run_name}: {local(start_s):%Y-%m-%d %H:%M} to {local(end_s):%Y-%m-%d %H:%M} "
                   f"local time ({tz})", fontsize=10)
    for name, label in (("t_top_c", "top layer"), ("t_backup_c", "backup sensor T_b (mid-height)"),
                        ("t_mean_c", "mean")):
        ax_t.plot(*series(EWH_STATE, name), label=label)
    for limit, label in ((band.t_min_c, "T_min"), (band.t_max_c, "T_max")):
        ax_t.axhline(limit, color="grey", linestyle="--", linewidth=0.8)
        ax_t.annotate(f"{label} {limit:g} C", (0.0, limit), xycoords=("axes fraction", "data"),
                      xytext=(3, 2), textcoords="offset points", fontsize=7, color="grey")
    ax_t.set_ylabel("temperature [C]")
    ax_t.set_xlabel(f"local time ({tz})")
    locator = AutoDateLocator(tz=tz)  # matplotlib's dates are UTC unless told otherwise
    ax_t.xaxis.set_major_locator(locator)
    ax_t.xaxis.set_major_formatter(ConciseDateFormatter(locator, tz=tz))
    ax_t.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return fig, len(t_in)


def plot_window(log: RunLog, start_s: float, end_s: float, out: Path,
                band: ComfortBand = ComfortBand(), run_name: str = "recording") -> int:
    """window_figure written to `out` as PNG (atomically); the number of steps plotted."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig, steps = window_figure(log, start_s, end_s, band, run_name)
    png = io.BytesIO()
    FigureCanvasAgg(fig).print_png(png)
    write_atomically(out, png.getvalue())
    return steps


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="analyze", description=__doc__.splitlines()[0])
    p.add_argument("mcap", type=Path, help="a recording (.mcap) of a run")
    p.add_argument("--json", type=Path, help="also write the summary to this JSON file (atomically)")
    p.add_argument("--plot", nargs=2, metavar=("START", "END"),
                   help="plot this window (ISO 8601; local time, Europe/Brussels, unless a zone is given)")
    p.add_argument("--out", type=Path, help="PNG file of the plot (required with --plot)")
    p.add_argument("--namespace", metavar="NS",
                   help="the loop to analyze, for a recording of several namespaces (default: "
                        "the recording's only one)")
    args = p.parse_args(argv)
    if args.plot and not args.out:
        p.error("--plot needs --out FILE.png")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        window = [parse_time(t) for t in args.plot] if args.plot else None
        summary, warnings, log = analyze(args.mcap, namespace=args.namespace)
    except (RecordingError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    for w in warnings:
        print(f"WARNING: {w}", file=sys.stderr)
    for note in log.notes.values():
        print(f"NOTE: {note}", file=sys.stderr)
    print(format_summary(summary))
    if "tariff_monitor" in summary:
        recorded = summary["tariff_monitor"]["bill_eur"]
        same = recorded == summary["bill_eur"]["total_eur"]
        print("the recorded tariff monitor agrees" if same else
              f"WARNING: the recorded tariff monitor said bill {recorded} EUR")
    if args.json:
        write_json_atomically(args.json, summary)
    if window:
        try:
            n = plot_window(log, window[0], window[1], args.out, run_name=args.mcap.stem)
        except RecordingError as err:
            print(f"error: {err}", file=sys.stderr)
            return 1
        print(f"plotted {n} steps to {args.out}")
    return 0 if not warnings else 1


if __name__ == "__main__":
    sys.exit(main())
