"""PV forecast state features of Peirelinck et al., Eq. 8 (F_E) and Eq. 9 (F_P), per local day.

F_E = E_day / (96/2 * dt * P_inv): the day's PV energy over a rough maximum, half a day at the
inverter limit, so the feature does not depend on the installation's size (Eq. 8).
F_P = max over the day's quarters of E_i / dt, the day's peak quarter-hour power (W) (Eq. 9).

Both are computed once per local (Europe/Brussels) calendar day and broadcast to that day's
steps; a daylight-saving day has 92 or 100 steps but the Eq. 8 denominator keeps its 96/2
quarters. Methods: ``perfect`` (the paper: the day's own measured values, a perfect day-ahead
forecast), ``persistence`` (yesterday's values; the first day of a series has no yesterday and
keeps its own), ``clearsky`` (the day's clear-sky PV of the same installation, an upper bound
any controller can compute without a weather service).
"""

from __future__ import annotations

import numpy as np

from ewh_sim.load import local_day_index

METHODS = ("perfect", "persistence", "clearsky")


def daily_features(pv_w: np.ndarray, local_day: np.ndarray, inverter_w: float,
                   step_s: float = 900.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(days, F_E, F_P in W) for each local day of a series, F_E by Eq. 8 and F_P by Eq. 9."""
    pv_w = np.asarray(pv_w, dtype=np.float64)
    local_day = np.asarray(local_day)
    if pv_w.ndim != 1 or pv_w.shape != local_day.shape:
        raise ValueError(f"pv_w {pv_w.shape} and local_day {local_day.shape} must be equal 1-D shapes")
    if pv_w.size == 0:
        raise ValueError("pv_w is empty")
    if np.any(np.diff(local_day) < 0):
        raise ValueError("local_day must be non-decreasing (a time-ordered series)")
    if not inverter_w > 0:
        raise ValueError(f"inverter_w must be > 0 W, got {inverter_w!r}")
    if not step_s > 0:
        raise ValueError(f"step_s must be > 0 s, got {step_s!r}")
    first = np.flatnonzero(np.r_[True, local_day[1:] != local_day[:-1]])
    energy_j = np.add.reduceat(pv_w, first) * step_s
    steps_per_day = 86400.0 / step_s
    f_e = energy_j / (steps_per_day / 2 * step_s * inverter_w)
    f_p = np.maximum.reduceat(pv_w, first)
    return local_day[first], f_e, f_p


def pv_forecast_features(pv_w: np.ndarray, local_day: np.ndarray, inverter_w: float,
                         step_s: float = 900.0, method: str = "perfect",
                         clear_sky_w: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-step (F_E, F_P in W): each step gets the forecast features of its local day."""
    if method not in METHODS:
        raise ValueError(f"forecast method must be one of {', '.join(METHODS)}, got {method!r}")
    source = pv_w
    if method == "clearsky":
        if clear_sky_w is None:
            raise ValueError("forecast method 'clearsky' needs clear_sky_w")
        source = clear_sky_w
    _, f_e, f_p = daily_features(source, local_day, inverter_w, step_s)
    day_of_step = np.cumsum(np.r_[0, np.asarray(local_day)[1:] != np.asarray(local_day)[:-1]])
    if method == "persistence":
        day_of_step = np.maximum(day_of_step - 1, 0)
    return f_e[day_of_step], f_p[day_of_step]


def house_forecast_features(house, method: str = "perfect",
                            clear_sky_w: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Forecast features of a HouseholdData, on its local days and its inverter limit P_inv.

    Measured data rarely state P_inv: without it the series' peak PV power stands in.
    """
    inverter_w = house.inverter_w or max(float(np.max(house.pv_w, initial=0.0)), 1.0)
    day = local_day_index(house.start_s, len(house), house.step_s)
    return pv_forecast_features(house.pv_w, day, inverter_w, house.step_s, method, clear_sky_w)
