"""Importing measured household files: schema, resampling, DST, gaps, plausibility, bad input.

Running this file as a script rewrites ewh_sim/data/example_measured.csv from `example_frame`.
"""

from datetime import datetime, timezone
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pandas as pd
import pytest

from ewh_sim import importer
from ewh_sim.importer import GAP_POLICIES, load_house, read_household

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "ewh_sim" / "data" / "example_measured.csv"
BRUSSELS = ZoneInfo("Europe/Brussels")
HEADER = "timestamp,pv_w,load_w,draw_l"


def example_frame(seed: int = 7) -> pd.DataFrame:
    """Three local days of 5-min data around the 31 October 2021 change, with UTC offsets.

    PV: a 2 kW clear-sky arch (sun up 06:20-16:10 UTC) times random cloudiness per hour;
    load: 150 W base, evening activity, lognormal scatter and random 2 kW kettle runs;
    draws: 2 morning showers of 40 L over 10 min, an evening 30 L draw, small random draws.
    """
    rng = np.random.default_rng(seed)
    utc = pd.date_range("2021-10-29T22:00Z", "2021-11-01T23:00Z", freq="5min", inclusive="left")
    local = utc.tz_convert(BRUSSELS)
    utc_h = (utc.hour + utc.minute / 60).to_numpy()
    local_h = (local.hour + local.minute / 60).to_numpy()
    n = utc.size
    clouds = np.repeat(rng.uniform(0.2, 1.0, n // 12 + 1), 12)[:n]
    pv = 2000 * np.clip(np.sin(np.pi * (utc_h - 6.33) / 9.83), 0, None) * clouds
    evening = (local_h >= 17) & (local_h < 23)
    load = (150 + 250 * evening) * rng.lognormal(-0.02, 0.2, n) + 2000 * (rng.random(n) < 0.01)
    draw = np.where((local_h >= 7) & (local_h < 7.5) & (np.round(local_h * 12) % 3 != 2), 20.0, 0.0)
    draw += np.where(np.isclose(local_h, 20.0), 30.0, 0.0)
    draw += np.where((local_h >= 8) & (local_h < 22) & (rng.random(n) < 0.03), 2.0, 0.0)
    return pd.DataFrame({"timestamp": [t.isoformat() for t in local], "pv_w": pv.round(1),
                         "load_w": load.round(1), "draw_l": draw.round(1)})


def write_example() -> None:
    example_frame().to_csv(EXAMPLE, index=False, lineterminator="\n")


def csv_file(tmp_path, rows, header=HEADER, name="house.csv", end="\n"):
    """A CSV file whose row i (0-based) is line i + 2, as an editor shows it."""
    path = tmp_path / name
    path.write_text("\n".join([header, *rows]) + end)
    return path


def regular_rows(start, n, interval_s=300, pv=0.0, load=500.0, draw=0.0, offset=True):
    """n rows from the local time `start`, written with their UTC offset or naive."""
    t0 = datetime.fromisoformat(start).replace(tzinfo=BRUSSELS).timestamp()
    rows = []
    for k in range(n):
        t = datetime.fromtimestamp(t0 + k * interval_s, BRUSSELS)
        stamp = t.isoformat() if offset else t.replace(tzinfo=None).isoformat()
        values = [v[k] if np.ndim(v) else v for v in (pv, load, draw)]
        rows.append(f"{stamp},{values[0]},{values[1]},{values[2]}")
    return rows


def raises(path, *fragments, **kwargs):
    with pytest.raises(ValueError) as err:
        read_household(path, **kwargs)
    message = str(err.value)
    for fragment in (str(path), *fragments):
        assert fragment in message, message
    return message


# --- the shipped example -----------------------------------------------------------------


def test_shipped_example_is_the_generator_output_and_imports():
    assert EXAMPLE.read_text() == example_frame().to_csv(index=False, lineterminator="\n")
    data = read_household(EXAMPLE)
    raw = pd.read_csv(EXAMPLE)
    assert data.name == "example_measured"
    assert data.start_s == datetime(2021, 10, 30, tzinfo=BRUSSELS).timestamp()
    assert len(data) == 3 * 96 + 4  # three local days, one of them 25 hours
    np.testing.assert_allclose(data.draw_l.sum(), raw.draw_l.sum(), rtol=1e-12)
    np.testing.assert_allclose(data.pv_w.sum() * 900, raw.pv_w.sum() * 300, rtol=1e-12)
    np.testing.assert_allclose(data.load_w.sum() * 900, raw.load_w.sum() * 300, rtol=1e-12)


# --- resampling ------------------------------------------------------------------------


@pytest.mark.parametrize("interval_s", [60, 300, 3600])
def test_resampling_conserves_energy_and_litres(tmp_path, interval_s):
    n = 2 * 86400 // interval_s
    rng = np.random.default_rng(interval_s)
    pv, load, draw = (rng.uniform(0, hi, n).round(3) for hi in (3000.0, 4000.0, 30.0))
    data = read_household(csv_file(tmp_path, regular_rows("2021-06-01T00:00", n, interval_s, pv, load, draw)))
    assert len(data) == 2 * 96 and data.start_s % 900 == 0
    np.testing.assert_allclose(data.pv_w.sum() * 900, pv.sum() * interval_s, rtol=1e-12)
    np.testing.assert_allclose(data.load_w.sum() * 900, load.sum() * interval_s, rtol=1e-12)
    np.testing.assert_allclose(data.draw_l.sum(), draw.sum(), rtol=1e-12)
    if interval_s == 3600:  # coarser: powers held, draws spread evenly
        np.testing.assert_allclose(data.pv_w, np.repeat(pv, 4))
        np.testing.assert_allclose(data.draw_l, np.repeat(draw / 4, 4))
    else:  # finer: time-weighted means, summed draws
        per = 900 // interval_s
        np.testing.assert_allclose(data.load_w, load.reshape(-1, per).mean(axis=1))
        np.testing.assert_allclose(data.draw_l, draw.reshape(-1, per).sum(axis=1))


def test_partial_steps_at_either_end_are_dropped(tmp_path):
    rows = regular_rows("2021-06-01T00:05", 8, load=np.arange(8) * 100.0 + 100)
    data = read_household(csv_file(tmp_path, rows))  # 00:05 .. 00:45: only 00:15-00:30 is whole
    assert len(data) == 2 and data.start_s == datetime(2021, 6, 1, 0, 15, tzinfo=BRUSSELS).timestamp()
    np.testing.assert_allclose(data.load_w, [400.0, 700.0])


def test_kw_columns_are_converted(tmp_path):
    path = csv_file(tmp_path, regular_rows("2021-06-01T00:00", 6, pv=2.5, load=0.4, draw=1.0),
                    header="timestamp,pv_kw,load_kw,draw_l")
    data = read_household(path)
    np.testing.assert_allclose(data.pv_w, 2500.0)
    np.testing.assert_allclose(data.load_w, 400.0)


def test_csv_and_parquet_give_the_same_data(tmp_path):
    frame = example_frame()
    csv_path = tmp_path / "h.csv"
    frame.to_csv(csv_path, index=False)
    text_path, typed_path, naive_path = (tmp_path / f"{n}.parquet" for n in ("text", "typed", "naive"))
    frame.to_parquet(text_path)
    typed = frame.assign(timestamp=pd.to_datetime(frame.timestamp, utc=True))
    typed.to_parquet(typed_path)
    naive = typed.timestamp.dt.tz_convert(BRUSSELS).dt.tz_localize(None)
    typed.assign(timestamp=naive).to_parquet(naive_path)
    expected = read_household(csv_path, name="h")
    for path in (text_path, typed_path, naive_path):
        got = read_household(path, name="h")
        assert (got.name, got.start_s, got.step_s) == (expected.name, expected.start_s, expected.step_s)
        for field in ("pv_w", "load_w", "draw_l"):
            np.testing.assert_array_equal(getattr(got, field), getattr(expected, field), err_msg=str(path))


# --- time zones and daylight-saving time -------------------------------------------------


def test_autumn_change_day_has_100_quarters_in_file_order(tmp_path):
    """Naive local times: the repeated 02:00-03:00 hour is summer time first, then winter time."""
    n = 25 * 12
    load = np.full(n, 300.0)
    load[24:36], load[36:48] = 1000.0, 2000.0  # first and second pass through 02:00-03:00
    rows = regular_rows("2021-10-31T00:00", n, load=load, offset=False)
    assert rows[24].startswith("2021-10-31T02:00:00,") and rows[36].startswith("2021-10-31T02:00:00,")
    data = read_household(csv_file(tmp_path, rows))
    assert len(data) == 100
    assert data.start_s == datetime(2021, 10, 30, 22, tzinfo=timezone.utc).timestamp()
    np.testing.assert_array_equal(data.load_w[8:12], 1000.0)  # 00:00-01:00 UTC
    np.testing.assert_array_equal(data.load_w[12:16], 2000.0)  # 01:00-02:00 UTC


def test_hourly_autumn_day_with_02_00_twice(tmp_path):
    rows = regular_rows("2021-10-31T00:00", 25, 3600, offset=False)
    assert [r[11:16] for r in rows[:5]] == ["00:00", "01:00", "02:00", "02:00", "03:00"]
    assert len(read_household(csv_file(tmp_path, rows))) == 100


def test_spring_change_day_has_92_quarters(tmp_path):
    rows = regular_rows("2022-03-27T00:00", 23 * 12, offset=False)
    assert not any(r.startswith("2022-03-27T02:") for r in rows)
    data = read_household(csv_file(tmp_path, rows))
    assert len(data) == 92
    assert data.stamp_s(len(data)) == datetime(2022, 3, 28, tzinfo=BRUSSELS).timestamp()


def test_a_local_time_the_clocks_skip_is_refused(tmp_path):
    rows = regular_rows("2022-03-27T01:00", 12, 300, offset=False)
    rows.insert(6, "2022-03-27T02:30:00,0,500,0")
    raises(csv_file(tmp_path, rows), "row 8, column timestamp", "2022-03-27T02:30:00", "does not exist")


def test_timestamps_with_offsets_ignore_the_timezone_argument(tmp_path):
    path = csv_file(tmp_path, regular_rows("2021-10-31T01:00", 36))
    a, b = read_household(path), read_household(path, timezone="America/New_York")
    assert a.start_s == b.start_s and len(a) == len(b) == 12


def test_naive_times_in_another_timezone(tmp_path):
    rows = [f"2021-06-01T{h:02d}:00:00,0,500,0" for h in range(3)]
    data = read_household(csv_file(tmp_path, rows), timezone="UTC")
    assert data.start_s == datetime(2021, 6, 1, tzinfo=timezone.utc).timestamp() and len(data) == 12


# --- gaps ------------------------------------------------------------------------------


def _gappy(tmp_path):
    """1 h of 5-min rows with 00:20 and 00:25 missing; PV 1000 W before, 2000 W after."""
    pv = np.where(np.arange(12) < 4, 1000.0, 2000.0)
    load = np.where(np.arange(12) < 4, 400.0, 800.0)
    rows = regular_rows("2021-06-01T00:00", 12, pv=pv, load=load, draw=3.0)
    del rows[4:6]
    return csv_file(tmp_path, rows)


def test_gaps_are_refused_by_default_listing_the_missing_timestamps(tmp_path):
    raises(_gappy(tmp_path), "2 missing 300 s interval(s)", "2021-06-01T00:20:00+02:00",
           "2021-06-01T00:25:00+02:00", "follows row 5", "column timestamp")


def test_many_gaps_list_the_first_few_and_the_count(tmp_path):
    rows = regular_rows("2021-06-01T00:00", 48)
    every_fourth_missing = [r for k, r in enumerate(rows) if k % 4 != 1]
    message = raises(csv_file(tmp_path, every_fourth_missing), "12 missing", "...")
    assert message.count("2021-06-01T") == 5


def test_zero_fill(tmp_path):
    data = read_household(_gappy(tmp_path), gap_policy="zero")
    # second quarter 00:15-00:30: 00:15 measured (1000 W, 400 W, 3 L), 00:20 and 00:25 filled
    mean_load = (4 * 400 + 6 * 800) / 10  # the file's mean measured load
    np.testing.assert_allclose(data.pv_w, [1000.0, 1000 / 3, 2000.0, 2000.0])
    np.testing.assert_allclose(data.load_w[1], (400 + 2 * mean_load) / 3)
    np.testing.assert_allclose(data.draw_l, [9.0, 3.0, 9.0, 9.0])


def test_interpolate_fill(tmp_path):
    data = read_household(_gappy(tmp_path), gap_policy="interpolate")
    # linear between 00:15 (1000 W) and 00:30 (2000 W): 00:20 -> 1333.3, 00:25 -> 1666.7
    np.testing.assert_allclose(data.pv_w[1], (1000 + 4000 / 3 + 5000 / 3) / 3)
    np.testing.assert_allclose(data.load_w[1], (400 + 1600 / 3 + 2000 / 3) / 3)
    np.testing.assert_allclose(data.draw_l, [9.0, 3.0, 9.0, 9.0])


def test_empty_values_are_gaps_under_a_fill_policy(tmp_path):
    rows = regular_rows("2021-06-01T00:00", 6, pv=1000.0, draw=1.0)
    rows[2] = rows[2].replace(",1000.0,", ",,")
    path = csv_file(tmp_path, rows)
    raises(path, "row 4, column pv_w", "empty or NaN")
    data = read_household(path, gap_policy="interpolate")
    np.testing.assert_allclose(data.pv_w, [1000.0, 1000.0])
    np.testing.assert_allclose(data.draw_l, [2.0, 3.0])


def test_unknown_gap_policy_lists_the_valid_names(tmp_path):
    with pytest.raises(ValueError, match="unknown gap_policy 'fill'; valid: refuse, zero, interpolate"):
        read_household(_gappy(tmp_path), gap_policy="fill")
    assert GAP_POLICIES == ("refuse", "zero", "interpolate")


# --- unit plausibility -------------------------------------------------------------------


@pytest.mark.parametrize("header, values, fragments", [
    ("timestamp,pv_w,load_w,draw_l", dict(pv=4.2), ["column pv_w", "4.2 W", "rename the column to pv_kw"]),
    ("timestamp,pv_w,load_w,draw_l", dict(load=0.45), ["column load_w", "rename the column to load_kw"]),
    ("timestamp,pv_kw,load_w,draw_l", dict(pv=3500.0), ["column pv_kw", "rename the column to pv_w"]),
    ("timestamp,pv_w,load_w,draw_l", dict(load=450_000.0), ["column load_w", "mean 450 kW", "divide"]),
    ("timestamp,pv_w,load_kw,draw_l", dict(load=450.0), ["column load_kw", "rename the column to load_w"]),
    ("timestamp,pv_w,load_w,draw_l", dict(draw=200.0), ["rows 2-4", "column draw_l", "600 L", "cumulative"]),
])
def test_unit_mistakes_are_caught(tmp_path, header, values, fragments):
    rows = regular_rows("2021-06-01T00:00", 6, **{"pv": 1000.0, "load": 500.0, **values})
    raises(csv_file(tmp_path, rows, header=header), *fragments)


def test_one_absurd_load_sample_in_a_plausible_file_is_refused(tmp_path):
    """A meter glitch of 2 MW in one quarter moves no mean, but it would set the capacity peak."""
    frame = example_frame()
    frame.loc[100, "load_w"] = 2_000_000.0
    path = tmp_path / "glitch.csv"
    frame.to_csv(path, index=False)
    raises(path, "row 102, column load_w", "2000 kW", frame.timestamp[100], "interpolate")
    frame.loc[100, "load_w"] = 45_000.0  # a big 3 x 63 A connection at its limit: still a household
    frame.to_csv(path, index=False)
    assert read_household(path).load_w.max() > 10_000
    load_kw = np.full(120, 0.4)
    load_kw[2] = 2000.0
    path = csv_file(tmp_path, regular_rows("2021-06-01T00:00", 120, load=load_kw),
                    header="timestamp,pv_w,load_kw,draw_l")
    raises(path, "row 4, column load_kw", "2000 kW")


# --- size limits -------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_a_huge_file_is_refused_before_it_is_read(tmp_path, suffix):
    path = tmp_path / f"huge{suffix}"
    with path.open("wb") as f:  # a sparse file: 200 MiB to stat(), no disk used
        f.truncate(importer.MAX_FILE_BYTES + 1)
    raises(path, f"{importer.MAX_FILE_BYTES + 1} bytes", "200 MiB")


def test_more_rows_than_the_limit_are_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(importer, "MAX_ROWS", 12)
    assert len(read_household(csv_file(tmp_path, regular_rows("2021-06-01T00:00", 12)))) == 4
    raises(csv_file(tmp_path, regular_rows("2021-06-01T00:00", 13)), "row 14", "more than 12 data rows")
    path = tmp_path / "rows.parquet"
    pd.read_csv(csv_file(tmp_path, regular_rows("2021-06-01T00:00", 13))).to_parquet(path)
    raises(path, "13 data rows, more than 12")


def test_a_sparse_span_is_refused_naming_the_longest_gap(tmp_path):
    """Three 1-min rows and a stray year: 200 years on a 60 s grid would not fit in memory."""
    rows = regular_rows("2021-06-01T00:00", 3, interval_s=60)
    rows.append("2221-06-01T00:00:00+02:00,0.0,500.0,0.0")
    for policy in ("refuse", "interpolate"):
        raises(csv_file(tmp_path, rows), "rows 2, 5, column timestamp", "73048 days", "60 s",
               "longest gap", "'2221-06-01T00:00:00+02:00' (row 5)", gap_policy=policy)


# --- bad input -------------------------------------------------------------------------

GOOD = regular_rows("2021-06-01T00:00", 6)


@pytest.mark.parametrize("rows, header, end, fragments", [
    (GOOD[:5] + [GOOD[5][:25]], HEADER, "", ["row 7, column timestamp", "truncated", "1 of 4"]),
    (GOOD[:5] + [GOOD[5][:-4]], HEADER, "", ["row 7, column load_w", "truncated", "3 of 4"]),
    ([",".join(r.split(",")[:2] + r.split(",")[3:]) for r in GOOD], "timestamp,pv_w,draw_l", "\n",
     ["header: missing column load_w or load_kw", "found: timestamp, pv_w, draw_l"]),
    (GOOD[:3] + ["2021-06-01 1:15,0,500,0"] + GOOD[4:], HEADER, "\n",
     ["row 5, column timestamp", "unparsable timestamp '2021-06-01 1:15'"]),
    (GOOD[:3] + ["2021-02-30T00:15:00+01:00,0,500,0"] + GOOD[4:], HEADER, "\n",
     ["row 5, column timestamp", "no such date"]),
    (GOOD[:2] + [GOOD[3], GOOD[2]] + GOOD[4:], HEADER, "\n", ["rows 4-5", "column timestamp", "backwards"]),
    (GOOD[:3] + [GOOD[2]] + GOOD[4:], HEADER, "\n", ["rows 4-5", "column timestamp", "duplicated"]),
    ([r.replace(",500.0,", ",nan,") if i in (1, 2, 4) else r for i, r in enumerate(GOOD)], HEADER, "\n",
     ["rows 3-4, 6, column load_w", "3 empty or NaN"]),
    ([r.replace(",0.0,500.0", ",-3.0,500.0") if i == 3 else r for i, r in enumerate(GOOD)], HEADER, "\n",
     ["row 5, column pv_w", "negative value -3"]),
    ([r[:-4] + ",-1.0" if i == 0 else r for i, r in enumerate(GOOD)], HEADER, "\n",
     ["row 2, column draw_l", "negative"]),
    ([r.replace(",500.0,", ",5OO,") if i == 1 else r for i, r in enumerate(GOOD)], HEADER, "\n",
     ["row 3, column load_w", "not a number: '5OO'"]),
    (GOOD[:2] + [GOOD[2] + ",7"] + GOOD[3:], HEADER, "\n", ["row 4", "5 fields"]),
    (GOOD[:2] + [GOOD[2][:-4]] + GOOD[3:], HEADER, "\n", ["row 4, column draw_l", "3 fields"]),
    (GOOD[:3] + [GOOD[3].replace(":15:00", ":17:00")] + GOOD[4:], HEADER, "\n",
     ["rows 4-5, column timestamp", "off the file's 300 s grid"]),
    ([GOOD[0], GOOD[1].replace("+02:00", "")] + GOOD[2:], HEADER, "\n", ["rows 2-3", "UTC offset"]),
    (GOOD[:1], HEADER, "\n", ["1 usable data row"]),
    ([], HEADER, "\n", ["no data rows below the header (row 1)"]),
])
def test_bad_input_names_file_row_and_column(tmp_path, rows, header, end, fragments):
    raises(csv_file(tmp_path, rows, header=header, end=end), *fragments)


def test_rows_are_numbered_as_an_editor_shows_them_with_bom_crlf_and_blank_lines(tmp_path):
    path = tmp_path / "excel.csv"
    rows = GOOD[:2] + [""] + [GOOD[2].replace(",0.0,500.0", ",-1,500.0")] + GOOD[3:]
    path.write_bytes(("\ufeff" + "\r\n".join([HEADER, *rows])).encode())
    raises(path, "row 5, column pv_w", "negative")
    path.write_bytes(("\ufeff" + "\r\n".join([HEADER, *GOOD[:2], "", *GOOD[2:]])).encode())
    assert len(read_household(path)) == 2  # a complete last line needs no line end


def test_an_empty_file_is_refused(tmp_path):
    path = tmp_path / "empty.csv"
    path.write_text("")
    raises(path, "empty file")


def test_a_truncated_parquet_file_is_refused(tmp_path):
    path = tmp_path / "cut.parquet"
    example_frame().to_parquet(path)
    path.write_bytes(path.read_bytes()[:-100])
    raises(path, "not a readable Parquet file")


def test_missing_file_and_unknown_suffix_are_value_errors(tmp_path):
    raises(tmp_path / "nope.csv", "no such file")
    raises(tmp_path / "house.xlsx", "unknown file type")


def test_unknown_timezone(tmp_path):
    with pytest.raises(ValueError, match="unknown timezone 'Mars/Olympus'"):
        read_household(EXAMPLE, timezone="Mars/Olympus")


# --- house names or files (what the playback node calls) ----------------------------------


def test_load_house_cuts_a_file_to_whole_days():
    assert len(load_house(str(EXAMPLE), days=0)) == 292
    assert len(load_house(str(EXAMPLE), days=1)) == 96
    assert len(load_house(str(EXAMPLE), days=30)) == 292  # a shorter file plays whole
    with pytest.raises(ValueError, match="days must be an integer >= 0"):
        load_house(str(EXAMPLE), days=-1)


if __name__ == "__main__":
    write_example()
