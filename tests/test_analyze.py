"""analyze --plot on the project's clock: a window given without a zone and the time axis are the
house's local time (Europe/Brussels), as every other plot and report; what the plot draws."""

from datetime import datetime, timezone

import numpy as np
import pytest
from matplotlib.dates import date2num

from ewh_control.recording.analyze import RunLog, parse_time, window_figure
from ewh_control.recording.bag import RecordingError
from ewh_sim.load import LOCAL_TZ
from msg_schemas.contract import EWH_COMMAND, EWH_POWER, EWH_STATE, HOUSEHOLD, TARIFF

OCT_2_LOCAL_MIDNIGHT_S = 1633125600.0  # 2021-10-01 22:00 UTC: Brussels is UTC+2 in October


def test_a_window_without_zone_is_local_time_and_a_zone_given_is_kept():
    assert parse_time("2021-10-02") == OCT_2_LOCAL_MIDNIGHT_S
    assert parse_time("2021-10-02T06:30") == OCT_2_LOCAL_MIDNIGHT_S + 6.5 * 3600
    assert parse_time("2022-01-15") == datetime(2022, 1, 14, 23, tzinfo=timezone.utc).timestamp()  # UTC+1
    assert parse_time("2021-10-02T00:00+00:00") == OCT_2_LOCAL_MIDNIGHT_S + 2 * 3600
    assert parse_time("2021-10-02T00:00Z") == OCT_2_LOCAL_MIDNIGHT_S + 2 * 3600


def _log(stamps: list[float]) -> RunLog:
    log = RunLog(steps={r.topic: {} for r in (HOUSEHOLD, EWH_STATE, EWH_COMMAND, EWH_POWER, TARIFF)})
    for i, s in enumerate(stamps):
        log.steps[HOUSEHOLD.topic][s] = {"stamp_s": s, "pv_w": 100.0 * i, "load_w": 300.0, "draw_l": 0.0}
        log.steps[EWH_POWER.topic][s] = {"stamp_s": s, "p_ewh_w": 2400.0 * (i % 2)}
        log.steps[EWH_STATE.topic][s] = {"stamp_s": s, "t_top_c": 55.0, "t_bottom_c": 40.0,
                                         "t_backup_c": 50.0 - i, "t_mean_c": 52.0}
    return log


def test_the_plot_is_drawn_against_local_time():
    stamps = [OCT_2_LOCAL_MIDNIGHT_S + 900.0 * k for k in range(32)]  # 00:00 to 07:45 local
    fig, steps = window_figure(_log(stamps), stamps[0], stamps[-1] + 900.0)
    assert steps == 32
    ax_p, ax_t = fig.axes
    for line in ax_p.lines + ax_t.lines[:3]:
        first = line.get_xdata()[0]
        assert first.utcoffset().total_seconds() == 7200 and (first.hour, first.minute) == (0, 0)
    # the tick labels: 06:00 local is 04:00 UTC
    labels = ax_t.xaxis.get_major_formatter().format_ticks(
        [date2num(datetime(2021, 10, 2, h, tzinfo=LOCAL_TZ)) for h in (3, 6)])
    assert labels[-1] == "06:00", labels
    assert "local time (Europe/Brussels)" in ax_t.get_xlabel() and "00:00" in ax_p.get_title()


def test_the_backup_sensor_is_named_as_everywhere_and_is_t_backup_c():
    stamps = [OCT_2_LOCAL_MIDNIGHT_S + 900.0 * k for k in range(4)]
    fig, _ = window_figure(_log(stamps), stamps[0], stamps[-1] + 900.0)
    lines = {line.get_label(): line for line in fig.axes[1].lines}
    assert np.array_equal(lines["backup sensor T_b (mid-height)"].get_ydata(), [50.0, 49.0, 48.0, 47.0])
    assert not any("bottom" in label for label in lines)


def test_an_empty_window_names_the_recordings_span_in_local_time():
    stamps = [OCT_2_LOCAL_MIDNIGHT_S + 900.0 * k for k in range(4)]
    with pytest.raises(RecordingError, match=r"covers 2021-10-02 00:00 to 2021-10-02 00:45 local time"):
        window_figure(_log(stamps), OCT_2_LOCAL_MIDNIGHT_S + 86400, OCT_2_LOCAL_MIDNIGHT_S + 2 * 86400)
