"""The tank step as first written, in numpy (about 480 numpy calls per step): the reference that
the compiled step (ewh_sim.tank_kernel) is checked against (tests/test_tank_kernel.py) and timed
beside (bench/tank_step.py). Not used by the package."""

from __future__ import annotations

import numpy as np

from ewh_sim.tank import StepResult, TwoLayerTank, heat_capacity_j_per_k


def numpy_step(tank: TwoLayerTank, on, draw_l) -> StepResult:
    """TwoLayerTank.step in numpy: the same state update and result, on `tank` in place."""
    p = tank.params
    on = np.broadcast_to(np.asarray(on, dtype=float), (tank.n,))
    draw = np.broadcast_to(np.asarray(draw_l, dtype=float), (tank.n,))
    if not np.all(np.isfinite(draw)) or np.any(draw < 0) or np.any(draw > p.max_draw_l_per_step):
        raise ValueError(
            f"draw_l must be finite and within [0, {p.max_draw_l_per_step:g}] L per step, got {draw}")
    if np.any((on != 0.0) & (on != 1.0)):
        raise ValueError(f"element command must be 0 or 1, got {on}")

    dv_tap_l = draw / p.n_substeps
    tap_span_k = p.tap_c - p.inlet_c
    p_on_w = p.rated_power_w * on
    t_top, t_bot = tank.t_top_c.copy(), tank.t_bottom_c.copy()
    draw_lk = np.zeros(tank.n)
    outlet_lc = np.zeros(tank.n)
    hot_l = np.zeros(tank.n)
    p_el_sum_w = np.zeros(tank.n)
    e_loss = np.zeros(tank.n)
    cutout = np.zeros(tank.n, dtype=bool)
    for _ in range(p.n_substeps):
        excess = t_top - p.inlet_c
        dv_l = dv_tap_l * (tap_span_k / np.maximum(excess, tap_span_k))
        draw_lk += dv_l * excess
        outlet_lc += dv_l * t_top
        hot_l += dv_l
        t_top = t_top + dv_l * (t_bot - t_top) / p.top_volume_l
        t_bot = t_bot + dv_l * (p.inlet_c - t_bot) / p.bottom_volume_l
        blocked = t_bot >= p.cutout_c
        cutout |= blocked
        p_el = np.where(blocked, 0.0, p_on_w)
        p_el_sum_w += p_el
        d_top = t_top - p.ambient_c
        d_bot = t_bot - p.ambient_c
        e_loss += tank._loss_top * d_top + tank._loss_bot * d_bot
        t_top = t_top - tank._g_top * d_top
        t_bot = t_bot - tank._g_bot * d_bot + p_el * tank._heat_bot
        inverted = t_bot > t_top
        t_mix = tank._f_top * t_top + tank._f_bot * t_bot
        t_top = np.where(inverted, t_mix, t_top)
        t_bot = np.where(inverted, t_mix, t_bot)
    cutout &= on > 0
    e_el = p_el_sum_w * p.substep_s
    e_loss += p_el_sum_w * tank._rest_bot
    e_draw = heat_capacity_j_per_k(1.0) * draw_lk
    tank.t_top_c, tank.t_bottom_c = t_top, t_bot
    t_outlet = np.full(tank.n, np.nan)
    np.divide(outlet_lc, hot_l, out=t_outlet, where=hot_l > 0)
    return StepResult(p_el_w=e_el / p.step_s, e_el_j=e_el, e_loss_j=e_loss, e_draw_j=e_draw,
                      t_outlet_c=t_outlet, cutout=cutout)
