"""The MDP of the paper (Sec. 2.2): reward Eq. 4 and state Eq. 7, vectorised over N houses.

Quarter-hour semantics, as in msg_schemas.contract: the state of step k is observed at its start
t_k (tank temperatures at t_k, the PV power of step k, the day's forecast features); the reward of
step k is computed from the mean powers over [t_k, t_k + 900 s) once the step has run. The
trainer and the agent node call these same functions.
"""

from __future__ import annotations

from datetime import datetime
from zoneinfo import ZoneInfo

import numpy as np

from tariff_monitor.tariff import ewh_self_consumption_w, net_power_w

P_C_KW = 2.5  # P^c of Eq. 4: the capacity tariff's minimum month peak
QUARTERS_PER_DAY = 96

STATE_FIELDS = ("mu_t", "mu_t1", "mu_t2", "mu_t3", "tb_minus_tmin", "f_e", "pv_over_f_p",
                "t_cos", "t_sin", "t")


def reward_kw(p_ewh_w, p_load_w, p_pv_w, p_c_kw: float = P_C_KW, grid_weight: float = 0.0):
    """Eq. 4: min(P^c - P_net, 0) + P_sc while the EWH draws power, else 0 (kW).

    P_net is Eq. 5 and P_sc Eq. 6, both from the step's mean powers. With `grid_weight` w > 0
    (PPOConfig.reward_grid_weight, issue #24, not the paper's) the EWH's power taken from the grid,
    P_EWH - P_sc, costs w per kW as well: Eq. 4 alone prices no offtake below P^c, so heating on
    half the element's power from PV scores as well as on PV alone and a night's heating is free.
    """
    p_ewh_w = np.asarray(p_ewh_w, dtype=float)
    p_net_kw = np.asarray(net_power_w(p_ewh_w, p_load_w, p_pv_w)) / 1000.0
    p_sc_kw = np.asarray(ewh_self_consumption_w(p_ewh_w, p_load_w, p_pv_w)) / 1000.0
    r = np.minimum(p_c_kw - p_net_kw, 0.0) + p_sc_kw
    if grid_weight:
        r = r - grid_weight * (p_ewh_w / 1000.0 - p_sc_kw)
    return np.where(p_ewh_w != 0.0, r, 0.0)


def quarter_of_day(stamps_s, timezone: str = "Europe/Brussels") -> np.ndarray:
    """The local-clock quarter t in {0..95} of each step start (Eq. 7's t).

    Local clock time, so on daylight-saving days quarters 8-11 are skipped (23-h day) or repeat
    (25-h day): t always means the same time of day to the occupants.
    """
    tz = ZoneInfo(timezone)
    stamps = np.atleast_1d(np.asarray(stamps_s, dtype=float))
    out = np.empty(stamps.shape, dtype=np.int64)
    for i, s in enumerate(stamps):
        out[i] = local_quarter(float(s), tz)
    return out


def local_quarter(stamp_s: float, tz: ZoneInfo) -> int:
    """quarter_of_day of one stamp, for a caller that holds the ZoneInfo (one decision a step)."""
    local = datetime.fromtimestamp(stamp_s, tz)
    return (local.hour * 60 + local.minute) // 15


def state(mu_history_c, t_backup_c, t_min_c, f_e, pv_w, f_p_w, quarter) -> np.ndarray:
    """Eq. 7 for N houses: rows of STATE_FIELDS.

    mu_history_c: (N, 4) mean tank temperatures mu_t, mu_{t-1}, mu_{t-2}, mu_{t-3} [C];
    f_e: Eq. 8 [-]; f_p_w: Eq. 9 [W] (a day without PV gives P_PV / F_P = 0); quarter: t.
    """
    mu = np.atleast_2d(np.asarray(mu_history_c, dtype=float))
    if mu.shape[1] != 4:
        raise ValueError(f"mu_history_c must hold 4 temperatures per house, got shape {mu.shape}")
    pv = np.asarray(pv_w, dtype=float)
    f_p = np.asarray(f_p_w, dtype=float)
    ratio = np.divide(pv, f_p, out=np.zeros(np.broadcast(pv, f_p).shape), where=f_p > 0)
    t = np.asarray(quarter, dtype=float)
    angle = 2.0 * np.pi * t / QUARTERS_PER_DAY
    x = np.empty((mu.shape[0], len(STATE_FIELDS)))  # columns filled in place (a step's hot path)
    x[:, :4] = mu
    x[:, 4] = np.asarray(t_backup_c, dtype=float) - t_min_c
    x[:, 5], x[:, 6], x[:, 7], x[:, 8], x[:, 9] = f_e, ratio, np.cos(angle), np.sin(angle), t
    return x


# --- Issue #24 levers (opt-in, PPOConfig.reward / critic_extra_state; not the paper's MDP) ------

# Columns the critic gets beside Eq. 17 with PPOConfig.critic_extra_state, each scaled to ~[0, 1].
EXTRA_FIELDS = ("net_load_kw_over_5", "month_peak_kw_over_5", "month_left", "draw_last_hour_l_over_100",
                "draw_next_hour_yesterday_l_over_100")


def month_calendar(stamps_s, timezone: str = "Europe/Brussels") -> tuple[np.ndarray, np.ndarray]:
    """Per step start: the local month as year * 12 + month - 1, and the share of that month
    still to come (1 at its first instant, -> 0 at its end), as the tariff meter's months (Eq. 1)."""
    tz = ZoneInfo(timezone)
    stamps = np.atleast_1d(np.asarray(stamps_s, dtype=float))
    month = np.empty(stamps.shape, dtype=np.int64)
    left = np.empty(stamps.shape)
    bounds: dict[int, tuple[float, float]] = {}
    for i, s in enumerate(stamps):
        local = datetime.fromtimestamp(float(s), tz)
        m = local.year * 12 + local.month - 1
        if m not in bounds:
            start = datetime(local.year, local.month, 1, tzinfo=tz).timestamp()
            nxt = datetime(local.year + local.month // 12, local.month % 12 + 1, 1, tzinfo=tz).timestamp()
            bounds[m] = (start, nxt)
        start, end = bounds[m]
        month[i], left[i] = m, (end - float(s)) / (end - start)
    return month, left


def marginal_bill_eur(p_ewh_w, p_load_w, p_pv_w, month_peak_w, step_s: float = 900.0,
                      tariff=None) -> np.ndarray:
    """The step's true marginal bill [EUR] of the EWH (Eq. 1-3), the alternative to Eq. 4's fixed P^c.

    Energy: (offtake with the EWH - offtake without it) x (lambda_E + lambda_tax^E); capacity:
    lambda_P / 12 per kW the step raises its month's floored peak max(P_floor, peak so far)
    (Eq. 1 averages 12 month peaks). `month_peak_w` is the month's highest offtake before this
    step [W] (0 at a month's first step). Injection earns lambda_inj on what the EWH does not
    absorb. The reward is minus this.
    """
    from tariff_monitor.tariff import TariffParams  # the meter's own prices

    t = TariffParams() if tariff is None else tariff
    h = step_s / 3600.0
    net_w = np.asarray(net_power_w(p_ewh_w, p_load_w, p_pv_w), dtype=float)
    base_w = np.asarray(net_power_w(0.0, p_load_w, p_pv_w), dtype=float)
    energy_kwh = (np.maximum(net_w, 0.0) - np.maximum(base_w, 0.0)) * h / 1000.0
    injected_kwh = (np.maximum(-base_w, 0.0) - np.maximum(-net_w, 0.0)) * h / 1000.0
    floor_w = t.peak_floor_kw * 1000.0
    before = np.maximum(np.asarray(month_peak_w, dtype=float), floor_w)
    raise_kw = (np.maximum(before, net_w) - before) / 1000.0
    return (energy_kwh * (t.energy_price_eur_per_kwh + t.energy_tax_eur_per_kwh)
            + injected_kwh * t.injection_price_eur_per_kwh
            + raise_kw * t.capacity_price_eur_per_kw_year / 12.0)


def extra_state(p_load_w, p_pv_w, month_peak_w, month_left, draw_last_hour_l,
                draw_next_hour_yesterday_l, peak_floor_kw: float = 2.5) -> np.ndarray:
    """EXTRA_FIELDS for N houses, shape (N, 5): the step's net household load (P_D - P_PV) and the
    month's floored peak so far [kW / 5], the share of the month left, and the litres drawn in the
    last hour and in the coming hour a day ago (a persistence forecast of the draw) [L / 100]."""
    load = np.asarray(p_load_w, dtype=float)
    out = np.empty((load.shape[0], len(EXTRA_FIELDS)))
    out[:, 0] = (load - np.asarray(p_pv_w, dtype=float)) / 5000.0
    out[:, 1] = np.maximum(np.asarray(month_peak_w, dtype=float) / 1000.0, peak_floor_kw) / 5.0
    out[:, 2] = month_left
    out[:, 3] = np.asarray(draw_last_hour_l, dtype=float) / 100.0
    out[:, 4] = np.asarray(draw_next_hour_yesterday_l, dtype=float) / 100.0
    return out
