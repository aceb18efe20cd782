"""One simulated year of a chunk of houses under one controller, compiled (numba): the batched
path of ewh_control.learning.env.run_controllers for a fleet.

Per step k, for every house at once, the same operations as EWHVecEnv.step with the scalar
controllers' act():
  1. the proposal u: HC keeps the applied u of the previous step; RBC asks 1 inside its window
     (a per-step table made by RuleBasedController.act itself) else keeps it; the greedy actor
     asks 1 where P(u=1) >= 0.5, its forward pass (Eq. 16 inputs, ewh_control.learning.
     numpy_policy) in float32 as NumpyPolicy computes it, for all the houses of the step at
     once (vectorised over the houses, each house's operations in the same order), ORed with
     its comfort floor (ewh_control.control.comfort_floor, the same float64 operations, the
     draw and the peak triggers) when it has one;
  2. the backup H (Eq. 10) on T_b decides the applied u;
  3. ewh_sim.tank_kernel.step_tanks, the plant's own compiled step, per tank size (houses of a
     chunk are grouped by tank size, each group with its TankParams' coefficients);
  4. the meter's sums as tariff_monitor.tariff.TariffMeter adds them (Eq. 5 net power, offtake
     and injection in kWh left to right, each local month's highest offtake), the comfort
     violations (a draw while the outlet is below T_min), each house's highest net power, and
     the feeder: the sum of every house's net power, in whole milliwatts (int64), so the sum
     does not depend on how the houses are chunked or ordered.
"""

from __future__ import annotations

import math

import numpy as np

from ewh_sim import tank_kernel

HC, RBC, ACTOR = 0, 1, 2


@tank_kernel._njit(error_model="numpy", nogil=True)
def _actor_u(t_b, t_mean, f_e, pv_share, quarter, net_load, t_min32, span32, t_max32, w0, b0, w1, b1,
             wq, bq, mix, expert, with_net_load, z, h1, h2, acc, logit, u):  # pragma: no cover - compiled
    """u[h] = 1 if P(u=1) >= 0.5 of house h's inputs (arrays over the houses, one quarter), in
    NumpyPolicy's float32 operations; z (inputs, N), h1, h2 (units, N), acc, logit (N), all
    float32: the layers' buffers, kept by the caller. Every unit's sum runs over its inputs in input order, then
    adds its bias, as a one-input forward pass does; the loop over the houses is the inner one,
    so the houses' sums run side by side (vectorised) with the same operations each."""
    n = t_b.size
    for h in range(n):
        z[0, h] = (np.float32(t_b[h]) - t_min32) / span32
        z[1, h] = (np.float32(t_mean[h]) - t_min32) / span32
        z[2, h] = np.float32(f_e[h])
        z[3, h] = np.float32(pv_share[h])
        z[4, h] = np.float32(quarter) / np.float32(96.0)
        if with_net_load:
            z[5, h] = np.float32(net_load[h])
    _dense_relu(z, w0, b0, h1)
    _dense_relu(h1, w1, b1, h2)
    for h in range(n):
        logit[h] = np.float32(0.0)  # summed over the mixture's terms
    for m in range(wq.shape[1]):
        for h in range(n):
            acc[h] = np.float32(0.0)
        for i in range(wq.shape[2]):
            w, row = wq[quarter, m, i], h2[i]
            for h in range(n):
                acc[h] += row[h] * w
        bias, weight = bq[quarter, m], mix[quarter, m]
        for h in range(n):
            logit[h] += (acc[h] + bias) * weight
    for h in range(n):
        x0 = np.float32(t_b[h])
        if expert and x0 <= t_min32:  # the expert actor's backup neuron (Eq. 10) in float32
            u[h] = 1.0
        elif expert and x0 >= t_max32:
            u[h] = 0.0
        elif logit[h] >= np.float32(0.0):  # p = 0.5 + 0.5 tanh(logit / 2) >= 0.5 for certain
            u[h] = 1.0
        elif logit[h] < np.float32(-1e-6):  # 0.5 tanh(logit / 2) < -2.5e-7: p below 0.5 (by
            u[h] = 0.0                       # more than float32's spacing there, 3e-8)
        else:  # between the two, p itself: the decision is NumpyPolicy's, without most tanh calls
            p = np.float32(0.5) + np.float32(0.5) * np.tanh(np.float32(0.5) * logit[h])
            u[h] = 1.0 if p >= np.float32(0.5) else 0.0


@tank_kernel._njit(error_model="numpy", nogil=True)
def _dense_relu(x, w, b, out):  # pragma: no cover - compiled
    """out[j, h] = max(0, sum over i in order of x[i, h] w[i, j], then + b[j]), float32."""
    for j in range(w.shape[1]):
        o = out[j]
        for h in range(o.size):
            o[h] = np.float32(0.0)
        for i in range(w.shape[0]):
            wij, xi = w[i, j], x[i]
            for h in range(o.size):
                o[h] += xi[h] * wij
        bj = b[j]
        for h in range(o.size):
            v = o[h] + bj
            o[h] = v if v > np.float32(0.0) else np.float32(0.0)


@tank_kernel._njit(error_model="numpy", nogil=True)
def _tap_litres(before, after, u, est):  # pragma: no cover - compiled
    """comfort_floor.tap_litres_drawn of one tank, est = (C [J/K], UA [W/K], P [W], T_amb [C],
    J per tap litre, step [s]) of its TankParams."""
    e_el = float(u) * est[2] * est[5]
    e_loss = est[1] * (0.5 * (before + after) - est[3]) * est[5]
    litres = (e_el - e_loss - est[0] * (after - before)) / est[4]
    return litres if litres > 0.0 else 0.0


@tank_kernel._njit(error_model="numpy", nogil=True)
def run_year(kind, window, quarter, month, day, groups, coeffs, top_fraction, t_min, t_max, t_init,
             pv_shape, orientation, kwp, load, draw, f_e, f_p, w0, b0, w1, b1, wq, bq, mix, expert,
             with_net_load, floor, est, kwh_per_w, feeder_mw, offtake_kwh, injection_kwh, ewh_kwh,
             month_peak_w, cold_draws, peak_w):  # pragma: no cover - compiled; run through fleet_sim.simulate
    """Run the houses (rows sorted by tank group; `groups` the row bounds of each group; t_init
    per row [C]) for load.shape[0] steps; the outputs (feeder_mw (S,), then per house) are filled in place.
    load, draw: (S, N) [W, L per step, already clipped to the tank]; f_e, f_p: (days, N);
    pv of house i at step k = pv_shape[orientation[i], k] * kwp[i] (0 without PV). The actor's
    comfort floor: floor = (raise [K], tap litres, guard [W], peak hours, Eq. 1's peak floor [W], draw
    days, day ago 0/1, draw hours, preempt [K]), off at raise 0; est (G, 6) per tank group as _tap_litres takes it."""
    n_steps, n = load.shape
    t_top = t_init.copy()
    t_bot = t_init.copy()
    new_top, new_bot = np.empty(n), np.empty(n)
    on = np.empty(n)
    u_prev = np.zeros(n, np.int64)
    p_el, e_el, e_loss, e_draw, t_out = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    cutout = np.empty(n, np.bool_)
    pv = np.empty(n)
    frac = np.empty(n)
    for g in range(groups.size - 1):
        frac[groups[g]:groups[g + 1]] = top_fraction[g]
    group = np.empty(n, np.int64)
    for g in range(groups.size - 1):
        group[groups[g]:groups[g + 1]] = g
    floor_on = kind == ACTOR and floor[0] > 0.0
    draw_days = int(floor[5])
    day_ago = floor[6] > 0.0         # a day ago's litres call for the floor too (FloorParams.day_ago)
    draw_hours = int(floor[7])       # the coming hours whose draws call for it (FloorParams.draw_hours)
    preempt = floor[8]               # K above T_min: heat wherever that tops no peak (FloorParams.preempt_c)
    slots = 96 * draw_days
    drawn = np.zeros((n, slots))     # the floor's days of estimated tap litres, slot = step % slots
    last_mu = np.empty(n)
    peak_steps = int(floor[3]) * 4   # the peak trigger: the day's net loads, the month's own peak
    net_day = np.zeros((n, 96))
    floor_peak, floor_month = np.zeros(n), np.full(n, -1, np.int64)
    z, h1, h2 = np.empty((w0.shape[0], n), np.float32), np.empty((w0.shape[1], n), np.float32), \
        np.empty((w1.shape[1], n), np.float32)
    acc, logit = np.empty(n, np.float32), np.empty(n, np.float32)
    t_mean, share, net_load, u_actor = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    t_min32, t_max32 = np.float32(t_min), np.float32(t_max)
    span32 = np.float32(t_max - t_min)
    for i in range(n):
        offtake_kwh[i] = 0.0
        injection_kwh[i] = 0.0
        ewh_kwh[i] = 0.0
        cold_draws[i] = 0
        peak_w[i] = -np.inf
        for m in range(month_peak_w.shape[1]):
            month_peak_w[i, m] = 0.0
    for k in range(n_steps):
        q, d, mo = quarter[k], day[k], month[k]
        for i in range(n):
            pv[i] = pv_shape[orientation[i], k] * kwp[i] if orientation[i] >= 0 else 0.0
        if kind == ACTOR:  # every house's inputs, then one forward pass over the houses
            for i in range(n):
                t_mean[i] = frac[i] * t_top[i] + (1.0 - frac[i]) * t_bot[i]
                share[i] = pv[i] / f_p[d, i] if f_p[d, i] > 0 else 0.0
                net_load[i] = (load[k, i] - pv[i]) / 5000.0
            _actor_u(t_bot, t_mean, f_e[d], share, q, net_load, t_min32, span32, t_max32, w0, b0, w1, b1,
                     wq, bq, mix, expert, with_net_load, z, h1, h2, acc, logit, u_actor)
        for i in range(n):
            t_b = t_bot[i]
            if kind == HC:
                u = u_prev[i]
            elif kind == RBC:
                u = 1 if window[k] else u_prev[i]
            else:
                u = int(u_actor[i])
                if floor_on:
                    element = est[group[i], 2]
                    if k > 0:
                        drawn[i, (k - 1) % slots] = _tap_litres(last_mu[i], t_mean[i], u_prev[i], est[group[i]])
                        if peak_steps > 0:  # the step just past, with the element as commanded
                            offtake = net_day[i, (k - 1) % 96] + float(u_prev[i]) * element
                            if offtake > floor_peak[i]:
                                floor_peak[i] = offtake
                    last_mu[i] = t_mean[i]
                    now = load[k, i] - pv[i]
                    if peak_steps > 0:
                        if mo != floor_month[i]:
                            floor_peak[i] = 0.0
                            floor_month[i] = mo
                        net_day[i, k % 96] = now
                    expected = -np.inf
                    for h in range(draw_hours):  # the coming hour h, dd days ago: k-96dd+4h .. k-96dd+4h+3
                        hour = 0.0
                        recent = 0.0
                        for dd in range(1, draw_days + 1):
                            for j in range(4):
                                past = k - 96 * dd + 4 * h + j
                                if past >= 0:
                                    hour += drawn[i, past % slots]
                                    if dd == 1:
                                        recent += drawn[i, past % slots]
                        hour /= draw_days
                        if day_ago and recent > hour:
                            hour = recent
                        if hour > expected:
                            expected = hour
                    want = now <= floor[2] and expected >= floor[1]
                    level = floor_peak[i] if floor_peak[i] > floor[4] else floor[4]
                    fits = peak_steps > 0 and now + element <= level  # heating now tops no peak
                    if fits and not want:
                        ahead = -np.inf  # the coming peak hours a day ago: steps k-95 ..
                        for j in range(1, peak_steps + 1):
                            if k - 96 + j >= 0 and net_day[i, (k - 96 + j) % 96] > ahead:
                                ahead = net_day[i, (k - 96 + j) % 96]
                        want = ahead + element > level
                    if t_b < t_min + floor[0] and want:
                        u = 1
                    if fits and t_b < t_min + preempt:  # ahead of the backup H (FloorParams.preempt_c)
                        u = 1
            if t_b <= t_min:  # the backup H, Eq. 10
                u = 1
            elif t_b >= t_max:
                u = 0
            on[i] = u
            u_prev[i] = u
        for g in range(groups.size - 1):
            a, b = groups[g], groups[g + 1]
            if a == b:
                continue
            status = tank_kernel.step_tanks(t_top[a:b], t_bot[a:b], on[a:b], draw[k, a:b], coeffs[g],
                                            new_top[a:b], new_bot[a:b], p_el[a:b], e_el[a:b],
                                            e_loss[a:b], e_draw[a:b], t_out[a:b], cutout[a:b])
            if status != tank_kernel.OK:
                return status
        t_top, new_top = new_top, t_top
        t_bot, new_bot = new_bot, t_bot
        total_mw = 0
        for i in range(n):
            net = p_el[i] + load[k, i] - pv[i]  # Eq. 5
            offtake = net if net >= 0.0 else 0.0
            offtake_kwh[i] += offtake * kwh_per_w
            injection_kwh[i] += (-net if -net >= 0.0 else 0.0) * kwh_per_w
            ewh_kwh[i] += p_el[i] * kwh_per_w
            if offtake > month_peak_w[i, mo]:
                month_peak_w[i, mo] = offtake
            if net > peak_w[i]:
                peak_w[i] = net
            if draw[k, i] > 0.0 and t_out[i] < t_min:
                cold_draws[i] += 1
            total_mw += math.floor(net * 1000.0 + 0.5)
        feeder_mw[k] = total_mw
    return tank_kernel.OK
