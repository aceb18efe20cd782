"""A user's own measured household data (CSV or Parquet) as 15-min HouseholdData.

The file schema is documented in docs/data-format.md. Every problem with a file is a
ValueError naming the file, the row (the 1-based line of a CSV file as an editor shows it,
the 1-based data row of a Parquet file) and the column; nothing is returned half-loaded.
Each row describes the interval that starts at its timestamp and lasts the file's resolution.
pandas and pyarrow load only when a file is read: a built-in house (the playback node's default,
the launcher's) needs neither (~80 MB resident).
"""

from __future__ import annotations

import csv
import io
import math
import os
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import numpy as np

if TYPE_CHECKING:
    import pandas as pd

from ewh_sim.datasets import builtin_house
from ewh_sim.household import STEP_S, HouseholdData

GAP_POLICIES = ("refuse", "zero", "interpolate")
# where a user sets the gap policy, for the error messages that ask for it
SET_GAP_POLICY = ("launcher: --gap-policy zero|interpolate; playback node: -p gap_policy:=zero|interpolate; "
                  "docs/data-format.md")
FILE_SUFFIXES = (".csv", ".parquet")

# Plausibility limits for one household, after conversion to W and L.
MIN_PEAK_W = 20.0  # a power column peaking below this (but above 0) holds kW, not W
MAX_PV_W = 100_000.0  # above any household PV installation: the values are 1000x too large
MAX_MEAN_LOAD_W = 20_000.0  # a mean inflexible load above this is W * 1000 (mW, or W in a kW column)
MAX_LOAD_W = 50_000.0  # one interval's load above any household connection (3 x 63 A at 400 V: 43.6 kVA)
MAX_DRAW_L_PER_900_S = 500.0  # 33 L/min for a whole quarter: beyond any household's taps

# Size limits, checked before the memory is taken, so a huge or sparse file is refused, not a
# MemoryError: 2 million rows is 3.8 years of 1-min data; 10 million intervals on the file's
# grid is 19 years of 1-min data (a sparse file with a stray year in a timestamp spans far more).
MAX_FILE_BYTES = 200 * 2**20
MAX_ROWS = 2_000_000
MAX_INTERVALS = 10_000_000

# Column alternatives per quantity and their factor to SI (W, L).
_COLUMNS = {
    "timestamp": {"timestamp": None},
    "pv": {"pv_w": 1.0, "pv_kw": 1000.0},
    "load": {"load_w": 1.0, "load_kw": 1000.0},
    "draw": {"draw_l": 1.0},
}
_MISSING_TEXT = {"", "nan", "na", "n/a", "null", "none"}
_ISO_8601 = (
    r"^\s*(\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}(?::\d{2}(?:\.\d+)?)?)\s*(Z|[+-]\d{2}(?::?\d{2})?)?\s*$"
)
_LISTED = 5  # how many rows or timestamps an error message lists before counting the rest


def is_household_file(house: str) -> bool:
    """A `house` naming a file rather than a built-in household."""
    return house.lower().endswith(FILE_SUFFIXES) or "/" in house or os.sep in house


def load_house(house: str, *, days: int, seed: int = 0, gap_policy: str = "refuse",
               timezone: str = "Europe/Brussels") -> HouseholdData:
    """A built-in household or a data file, cut to its first `days` days (0 = all of it)."""
    if not is_household_file(house):
        return builtin_house(house, days=days or None, seed=seed)
    if isinstance(days, bool) or not isinstance(days, int) or days < 0:
        raise ValueError(f"days must be an integer >= 0 (0 = the whole file), got {days!r}")
    data = read_household(house, gap_policy=gap_policy, timezone=timezone)
    n_steps = round(days * 86400 / data.step_s)
    return data.window(0, n_steps) if 0 < n_steps < len(data) else data


def read_household(path: str | os.PathLike, *, name: str | None = None,
                   timezone: str = "Europe/Brussels", gap_policy: str = "refuse",
                   step_s: int = STEP_S) -> HouseholdData:
    """Read, check and resample a measured household file to uniform UTC steps of step_s seconds.

    Powers are time-weighted means and draws are summed, so energy and litres are conserved.
    Naive timestamps are local time in `timezone`; timestamps with a UTC offset ignore it.
    Partial steps at either end are dropped. Missing intervals follow `gap_policy`.
    """
    path = Path(path)
    if gap_policy not in GAP_POLICIES:
        raise ValueError(f"unknown gap_policy {gap_policy!r}; valid: {', '.join(GAP_POLICIES)}")
    if isinstance(step_s, bool) or not isinstance(step_s, int) or not 0 < step_s <= 86400:
        raise ValueError(f"step_s must be an integer number of seconds in 1..86400, got {step_s!r}")
    try:
        tz = ZoneInfo(timezone)
    except (ZoneInfoNotFoundError, ValueError):
        raise ValueError(f"unknown timezone {timezone!r}; use an IANA name such as Europe/Brussels") from None
    table = _Table.read(path)
    t_s = table.utc_seconds(tz)
    pv_w, load_w, draw_l = (table.values(q) for q in ("pv", "load", "draw"))
    if gap_policy == "refuse":
        for quantity, values in (("pv", pv_w), ("load", load_w), ("draw", draw_l)):
            table.check_nan(quantity, values)
    else:  # a row with an empty value becomes a missing interval, filled like any other
        keep = np.isfinite(pv_w) & np.isfinite(load_w) & np.isfinite(draw_l)
        table, t_s = table.subset(keep), t_s[keep]
        pv_w, load_w, draw_l = pv_w[keep], load_w[keep], draw_l[keep]
    table.check_order(t_s)
    interval_s = table.interval_s(t_s, step_s)
    table.check_plausible(pv_w, load_w)
    return _resample(table, tz, gap_policy, step_s, name or path.stem, t_s, interval_s,
                     pv_w, load_w, draw_l)


class _Table:
    """The raw rows of one file: the chosen columns, each row's user-visible number and labels."""

    def __init__(self, path: Path, columns: dict[str, pd.Series], names: dict[str, str],
                 rows: np.ndarray):
        self.path, self.columns, self.names, self.rows = path, columns, names, rows

    @classmethod
    def read(cls, path: Path) -> _Table:
        suffix = path.suffix.lower()
        if suffix not in FILE_SUFFIXES:
            raise ValueError(f"{path}: unknown file type {path.suffix!r}; expected .csv or .parquet")
        if not path.is_file():
            raise ValueError(f"{path}: no such file")
        try:
            size = path.stat().st_size
            if size > MAX_FILE_BYTES:
                raise ValueError(f"{path}: {size} bytes, more than the {MAX_FILE_BYTES // 2**20} MiB "
                                 "this reader takes; keep only the columns timestamp, pv, load and "
                                 "draw, or split the file by year")
            raw = path.read_bytes()
        except OSError as err:
            raise ValueError(f"{path}: cannot read: {err.strerror}") from None
        frame, rows = (_read_csv if suffix == ".csv" else _read_parquet)(path, raw)
        names = {}
        missing = []
        for quantity, variants in _COLUMNS.items():
            present = [v for v in variants if v in frame]
            if len(present) > 1:
                raise ValueError(f"{path}: columns {' and '.join(present)} both present; keep one")
            if present:
                names[quantity] = present[0]
            else:
                missing.append(" or ".join(variants))
        if missing:
            raise ValueError(f"{path}: header: missing column {', '.join(missing)} (found: "
                             f"{', '.join(frame) or 'none'}); see docs/data-format.md")
        return cls(path, {q: frame[c].reset_index(drop=True) for q, c in names.items()}, names, rows)

    def subset(self, keep: np.ndarray) -> _Table:
        columns = {q: s[keep].reset_index(drop=True) for q, s in self.columns.items()}
        return _Table(self.path, columns, self.names, self.rows[keep])

    def error(self, quantity: str, indices, problem: str) -> ValueError:
        """A ValueError naming the file, the rows (from row indices) and the column."""
        return ValueError(f"{self.path}: {_rows_text(self.rows, np.atleast_1d(indices))}, "
                          f"column {self.names[quantity]}: {problem}")

    def label(self, i: int) -> str:
        return str(self.columns["timestamp"].iloc[i]).strip()

    def utc_seconds(self, tz: ZoneInfo) -> np.ndarray:
        """UTC epoch seconds of each row; naive local times resolved in `tz`."""
        import pandas as pd

        stamps = self.columns["timestamp"]
        if isinstance(stamps.dtype, pd.DatetimeTZDtype):
            utc = stamps.dt.tz_convert("UTC").dt.tz_localize(None)
            naive = None
        elif pd.api.types.is_datetime64_dtype(stamps):
            utc, naive = None, stamps
        elif pd.api.types.is_string_dtype(stamps):
            utc, naive = self._parse_text(stamps.astype(str))
        else:
            raise self.error("timestamp", 0, f"holds {stamps.dtype}; expected ISO 8601 text or a "
                                             "Parquet timestamp")
        if naive is not None:
            utc = self._localize(naive, tz)
        bad = np.flatnonzero(utc.isna().to_numpy())
        if bad.size:
            raise self.error("timestamp", bad, f"empty timestamp {self.label(bad[0])!r}")
        ns = utc.dt.as_unit("ns").to_numpy().view(np.int64)
        bad = np.flatnonzero(ns % 1_000_000_000)
        if bad.size:
            raise self.error("timestamp", bad[0], f"{self.label(bad[0])} is not on a whole second")
        return ns // 1_000_000_000

    def _parse_text(self, text: pd.Series) -> tuple[pd.Series | None, pd.Series | None]:
        import pandas as pd

        parts = text.str.extract(_ISO_8601)
        bad = np.flatnonzero(parts[0].isna().to_numpy())
        if bad.size:
            raise self.error("timestamp", bad[0], f"unparsable timestamp {self.label(bad[0])!r}; "
                                                  "expected ISO 8601 such as 2021-10-31T02:30:00+01:00")
        with_offset = parts[1].notna().to_numpy()
        if with_offset.any() and not with_offset.all():
            i = int(np.flatnonzero(with_offset != with_offset[0])[0])
            raise self.error("timestamp", [0, i], "mixes timestamps with and without a UTC offset "
                                                  f"({self.label(0)!r}, {self.label(i)!r}); write all alike")
        if with_offset.all():
            parsed = pd.to_datetime(parts[0] + parts[1], format="ISO8601", utc=True, errors="coerce")
        else:
            parsed = pd.to_datetime(parts[0], format="ISO8601", errors="coerce")
        bad = np.flatnonzero(parsed.isna().to_numpy())
        if bad.size:
            raise self.error("timestamp", bad[0], f"no such date or time: {self.label(bad[0])!r}")
        if with_offset.all():
            return parsed.dt.tz_localize(None), None
        return None, parsed

    def _localize(self, naive: pd.Series, tz: ZoneInfo) -> pd.Series:
        """Local clock times to naive UTC; the repeated autumn hour is resolved by file order.

        In a run of ambiguous rows the times before the clock goes back (a row not later than
        the one before it) are the first, summer-time pass, the rest the second pass.
        """
        n = naive.size
        summer = naive.dt.tz_localize(tz, ambiguous=np.ones(n, bool), nonexistent="NaT")
        winter = naive.dt.tz_localize(tz, ambiguous=np.zeros(n, bool), nonexistent="NaT")
        gone = np.flatnonzero((summer.isna() & naive.notna()).to_numpy())
        if gone.size:
            raise self.error("timestamp", gone, f"local time {self.label(gone[0])} does not exist in "
                                                f"{tz.key} (the clocks skip it when summer time starts)")
        summer = summer.dt.tz_convert("UTC").dt.tz_localize(None)
        winter = winter.dt.tz_convert("UTC").dt.tz_localize(None)
        ambiguous = (summer != winter).to_numpy()
        second_pass = np.zeros(n, bool)
        local = naive.to_numpy()
        rows = np.flatnonzero(ambiguous)
        for run in np.split(rows, np.flatnonzero(np.diff(rows) != 1) + 1):
            back = np.flatnonzero(np.diff(local[run]) <= np.timedelta64(0))
            if back.size:
                second_pass[run[back[0] + 1]:run[-1] + 1] = True
        return winter.where(second_pass, summer)

    def values(self, quantity: str) -> np.ndarray:
        """The column as float W or L; empty cells are NaN, refused unless a gap policy fills them."""
        import pandas as pd

        series, column = self.columns[quantity], self.names[quantity]
        if pd.api.types.is_numeric_dtype(series) and not pd.api.types.is_bool_dtype(series):
            values = series.to_numpy(dtype=np.float64, na_value=np.nan)
        elif pd.api.types.is_string_dtype(series):
            text = series.astype(str).str.strip()
            values = pd.to_numeric(text, errors="coerce").to_numpy(dtype=np.float64, na_value=np.nan)
            bad = np.flatnonzero(np.isnan(values) & ~text.str.lower().isin(_MISSING_TEXT).to_numpy())
            if bad.size:
                raise self.error(quantity, bad[0], f"not a number: {text.iloc[bad[0]]!r}")
        else:
            raise self.error(quantity, 0, f"holds {series.dtype}; expected numbers")
        bad = np.flatnonzero(np.isinf(values))
        if bad.size:
            raise self.error(quantity, bad[0], f"not finite: {values[bad[0]]}")
        bad = np.flatnonzero(values < 0)
        if bad.size:
            hint = {"pv": "set small negative night readings (inverter standby) to 0",
                    "load": "if this is net grid power, add the PV power back",
                    "draw": "draws are litres taken from the tank"}[quantity]
            raise self.error(quantity, bad, f"negative value {values[bad[0]]:g}: {hint}")
        return values * _COLUMNS[quantity][column]

    def check_nan(self, quantity: str, values: np.ndarray) -> None:
        bad = np.flatnonzero(np.isnan(values))
        if bad.size:
            raise self.error(quantity, bad, f"{bad.size} empty or NaN value(s); fix them, or fill "
                                            f"them on purpose with a gap policy ({SET_GAP_POLICY})")

    def check_order(self, t_s: np.ndarray) -> None:
        if t_s.size < 2:
            raise ValueError(f"{self.path}: {t_s.size} usable data row(s); at least two are needed "
                             "to know the interval length")
        step = np.diff(t_s)
        bad = np.flatnonzero(step <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            problem = ("duplicated timestamp" if step[i - 1] == 0 else "timestamp goes backwards:")
            raise self.error("timestamp", [i - 1, i], f"{problem} {self.label(i)!r} after "
                                                      f"{self.label(i - 1)!r}; timestamps must increase")

    def interval_s(self, t_s: np.ndarray, step_s: int) -> int:
        """The file's resolution: its most common timestamp step; every step is a whole multiple."""
        steps, counts = np.unique(np.diff(t_s), return_counts=True)
        interval = int(steps[np.argmax(counts)])
        off = np.flatnonzero(np.diff(t_s) % interval)
        if off.size:
            i = int(off[0]) + 1
            raise self.error("timestamp", [i - 1, i], f"{self.label(i)!r} is off the file's "
                                                      f"{interval} s grid (previous {self.label(i - 1)!r})")
        if t_s[0] % math.gcd(interval, step_s):
            raise self.error("timestamp", 0, f"{interval} s intervals from {self.label(0)!r} straddle "
                                             f"the {step_s} s step boundaries")
        return interval

    def check_plausible(self, pv_w: np.ndarray, load_w: np.ndarray) -> None:
        """Catch W-vs-kW mix-ups, which give results off by a factor of 1000 without failing."""
        for quantity, values in (("pv", pv_w), ("load", load_w)):
            column = self.names[quantity]
            peak, i = values.max(), int(values.argmax())
            if 0 < peak < MIN_PEAK_W:
                fix = (f"if it is kW, rename the column to {quantity}_kw" if column.endswith("_w")
                       else "check the unit")
                raise self.error(quantity, i, f"maximum {peak:g} W over the whole file is implausibly "
                                              f"small for a household; {fix}")
        peak, i = pv_w.max(), int(pv_w.argmax())
        if peak > MAX_PV_W:
            raise self.error("pv", i, f"maximum {peak / 1000:g} kW is beyond any household PV; "
                                      f"{self._too_large_fix('pv')}")
        mean = load_w.mean()
        if mean > MAX_MEAN_LOAD_W:
            raise self.error("load", np.arange(self.rows.size), f"mean {mean / 1000:g} kW is beyond a "
                                                                f"household; {self._too_large_fix('load')}")
        bad = np.flatnonzero(load_w > MAX_LOAD_W)
        if bad.size:  # one absurd sample (a meter glitch) moves no mean but sets a capacity peak
            raise self.error("load", bad, f"{load_w[bad[0]] / 1000:g} kW at {self.label(bad[0])} is "
                                          f"beyond any household connection ({MAX_LOAD_W / 1000:g} kW); "
                                          "correct the row, or delete it and choose gap_policy "
                                          f"'interpolate'; if many rows are this large, "
                                          f"{self._too_large_fix('load')}")

    def _too_large_fix(self, quantity: str) -> str:
        if self.names[quantity].endswith("_kw"):
            return f"the values look like W: rename the column to {quantity}_w"
        return "the values look 1000x too large (mW?): divide them by 1000"


def _read_csv(path: Path, raw: bytes) -> tuple[dict[str, pd.Series], np.ndarray]:
    """Columns as text and each record's line number; blank lines are skipped."""
    import pandas as pd

    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        line = raw.count(b"\n", 0, err.start) + 1
        raise ValueError(f"{path}: row {line}: not UTF-8 text ({err.reason})") from None
    reader = csv.reader(io.StringIO(text, newline=""))
    header, records, lines = None, [], []
    try:
        for fields in reader:
            if not fields:
                continue
            if header is None:
                header, header_line = [f.strip() for f in fields], reader.line_num
            else:
                if len(records) == MAX_ROWS:
                    raise ValueError(f"{path}: row {reader.line_num}: more than {MAX_ROWS} data rows; "
                                     "split the file by year, or resample it to a coarser interval")
                records.append(fields)
                lines.append(reader.line_num)
    except csv.Error as err:
        raise ValueError(f"{path}: row {reader.line_num}: {err}") from None
    if header is None:
        raise ValueError(f"{path}: empty file: no header, no data rows")
    if not records:
        raise ValueError(f"{path}: no data rows below the header (row {header_line})")
    repeated = sorted({c for c in header if header.count(c) > 1})
    if repeated:
        raise ValueError(f"{path}: row {header_line}: column {', '.join(repeated)} appears twice")
    width = len(header)
    for fields, line in zip(records, lines):
        if len(fields) != width:
            if line == lines[-1] and len(fields) < width and not text.endswith(("\n", "\r")):
                raise ValueError(f"{path}: row {line}, column {header[len(fields) - 1]}: truncated file: "
                                 f"the last line stops after {len(fields)} of {width} fields")
            where = f", column {header[len(fields)]}" if len(fields) < width else ""
            raise ValueError(f"{path}: row {line}{where}: {len(fields)} fields, the header (row "
                             f"{header_line}) has {width}")
    frame = {c: pd.Series([r[j] for r in records], dtype=str) for j, c in enumerate(header)}
    return frame, np.array(lines)


def _read_parquet(path: Path, raw: bytes) -> tuple[dict[str, pd.Series], np.ndarray]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        file = pq.ParquetFile(pa.BufferReader(raw))
        if file.metadata.num_rows > MAX_ROWS:
            raise ValueError(f"{path}: {file.metadata.num_rows} data rows, more than {MAX_ROWS}; split "
                             "the file by year, or resample it to a coarser interval")
        table = file.read()
    except (OSError, pa.ArrowException) as err:
        raise ValueError(f"{path}: not a readable Parquet file (truncated or damaged?): {err}") from None
    if table.num_rows == 0:
        raise ValueError(f"{path}: empty file: no data rows")
    frame = table.to_pandas()
    return {str(c): frame[c] for c in frame.columns}, np.arange(1, table.num_rows + 1)


def _rows_text(rows: np.ndarray, indices: np.ndarray) -> str:
    """'row 7' or 'rows 7-9, 12': runs of consecutive records, the first few of them."""
    indices = np.unique(indices)
    if indices.size == 1:
        return f"row {rows[indices[0]]}"
    runs = np.split(indices, np.flatnonzero(np.diff(indices) != 1) + 1)
    parts = [f"{rows[r[0]]}" if r.size == 1 else f"{rows[r[0]]}-{rows[r[-1]]}" for r in runs[:_LISTED]]
    more = f" and {len(runs) - _LISTED} more runs ({indices.size} rows)" if len(runs) > _LISTED else ""
    return f"rows {', '.join(parts)}{more}"


def _resample(table: _Table, tz: ZoneInfo, gap_policy: str, step_s: int, name: str,
              t_s: np.ndarray, interval_s: int, pv_w: np.ndarray, load_w: np.ndarray,
              draw_l: np.ndarray) -> HouseholdData:
    """Split rows into cells of gcd(interval, step) seconds, fill gaps, then average or sum per step."""
    cell_s = math.gcd(interval_s, step_s)
    per_row, per_step = interval_s // cell_s, step_s // cell_s
    first_cell = (t_s - t_s[0]) // cell_s
    n_cells = int(first_cell[-1]) + per_row
    if n_cells > MAX_INTERVALS:  # a sparse file: few rows, but a span too long to hold on its grid
        i = int(np.argmax(np.diff(t_s))) + 1
        raise table.error("timestamp", [0, t_s.size - 1],
                          f"the rows span {(t_s[-1] - t_s[0]) / 86400:.0f} days, {n_cells} intervals of "
                          f"{cell_s} s, more than the {MAX_INTERVALS} this reader takes; the longest gap "
                          f"is from {table.label(i - 1)!r} (row {table.rows[i - 1]}) to "
                          f"{table.label(i)!r} (row {table.rows[i]}): check those timestamps, or split "
                          "the file")
    row_of_cell = np.full(n_cells, -1)
    row_of_cell[(first_cell[:, None] + np.arange(per_row)).ravel()] = np.repeat(np.arange(t_s.size), per_row)
    measured = row_of_cell >= 0
    pv_c = np.where(measured, pv_w[row_of_cell], np.nan)
    load_c = np.where(measured, load_w[row_of_cell], np.nan)
    draw_c = np.where(measured, draw_l[row_of_cell] / per_row, 0.0)
    first_s = -(-int(t_s[0]) // step_s) * step_s
    n_steps = (int(t_s[-1]) + interval_s) // step_s - first_s // step_s
    if n_steps < 1:
        raise ValueError(f"{table.path}: the data cover less than one whole {step_s} s step")
    kept = slice((first_s - int(t_s[0])) // cell_s, (first_s - int(t_s[0])) // cell_s + n_steps * per_step)
    gap_cells = np.flatnonzero(~measured[kept]) + kept.start
    if gap_cells.size and gap_policy == "refuse":
        starts = t_s[0] + np.unique(gap_cells - gap_cells % per_row) * cell_s
        listed = ", ".join(datetime.fromtimestamp(int(t), tz).isoformat() for t in starts[:_LISTED])
        raise ValueError(
            f"{table.path}: column {table.names['timestamp']}: {starts.size} missing {interval_s} s "
            f"interval(s): {listed}{', ...' if starts.size > _LISTED else ''}; the first gap follows "
            f"row {table.rows[row_of_cell[gap_cells[0] - 1]]}; fill them on purpose with a gap policy "
            f"({SET_GAP_POLICY})")
    if gap_policy == "zero":
        pv_c[~measured], load_c[~measured] = 0.0, load_w.mean()
    elif gap_policy == "interpolate":
        x = np.arange(n_cells)
        for cells in (pv_c, load_c):
            cells[~measured] = np.interp(x[~measured], x[measured], cells[measured])
    draw_steps = draw_c[kept].reshape(n_steps, per_step).sum(axis=1)
    limit_l = MAX_DRAW_L_PER_900_S * step_s / 900
    bad = np.flatnonzero(draw_steps > limit_l)
    if bad.size:
        k = int(bad[0])
        rows = row_of_cell[kept][k * per_step:(k + 1) * per_step]
        when = datetime.fromtimestamp(first_s + k * step_s, tz).isoformat()
        raise table.error("draw", rows[rows >= 0], f"{draw_steps[k]:.0f} L drawn in the step from {when}: "
                                                   f"more than {limit_l:g} L per {step_s} s is implausible; "
                                                   "draw_l must be litres drawn in each interval (not mL, "
                                                   "not a cumulative meter reading)")
    return HouseholdData(
        name=name,
        start_s=float(first_s),
        pv_w=pv_c[kept].reshape(n_steps, per_step).mean(axis=1),
        load_w=load_c[kept].reshape(n_steps, per_step).mean(axis=1),
        draw_l=draw_steps,
        step_s=step_s,
    )
