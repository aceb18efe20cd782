"""The comfort floor: heat ahead of the draws a house usually takes, from what the agent observes.

The backup H (Eq. 10) heats only once T_b reaches T_min, which is too late for a large draw: the
tank then has too little hot water left and the outlet falls below T_min mid-draw (a cold draw).
The floor raises the threshold to T_min + `raise_c` during the hours before the draws it expects,
and only there, so the learner keeps its freedom the rest of the day.

What it expects comes from the tank's own heat balance, not from a flow meter (the agent node has
none): over a step the mean temperature mu (Eq. 7) changes by

    C dmu = P u dt - UA (mu - T_amb) dt - E_draw,     E_draw = rho c_p V_tap (T_tap - T_in)

(ewh_sim.tank's energy balance; the mixing valve delivers V_tap litres at T_tap), so the litres
drawn at the tap in the step just past follow from two readings of mu and the command. The last
`draw_days` days of those estimates are kept per house; the forecast of the coming hour is its
mean litres over those days at the same hour (1 day: persistence, which misses draws that come
at another time each day; over a week it is the hour's draw frequency). With `day_ago` either
forecast calls for the floor, the week's mean or a day ago's litres: a draw that came back at
the same hour yesterday is pre-heated for even where the week's mean is below the threshold.
With `draw_hours` H the floor heats ahead of any of the coming H hours that expects a draw, so a
tank can be heated before the evening's load rises past the guard instead of during it.
The trainer and the agent node run the same code (N houses at once, or one).

Peaks (`peak_hours`, issue #24): the learner lets the tank run down to T_min, and the backup H
then heats whenever T_b gets there, often in the evening on top of the household's highest load,
which sets the month's peak (Eq. 1). With `peak_hours` the floor also heats ahead of the hours
whose net load a day ago, with the element on, would top the month's peak so far (floored at
2.5 kW, Eq. 1), while heating now does not: the tank then rides through those hours on its own
heat. The month's peak is the agent's own figure (net load + u_prev x rated power per step).
With `preempt_c` (beside `peak_hours`) the floor also heats whenever T_b is within preempt_c of
T_min and heating now tops no peak: the backup H would heat within the hour anyway (the next
draw, or the losses, take T_b to T_min), and then at whatever load the house has, e.g. on the
evening's peak after a holiday whose low load a day ago left the peak trigger silent.

Each house its own margin (`adapt_step_c`, issue #24): how far above T_min the tank must be
before a draw depends on the house (the size and spacing of its draws), and a margin that keeps
one house as warm as HC wastes heat in another. With `adapt_step_c` the draw trigger's raise is
per house and moves by dual ascent on the agent's own comfort against HC's: two tank models run
on the estimated draws, one restarted from the readings each step with the agent's command (the
agent's own outlet temperature) and one free-running under HC (what HC's tank would have done
with the same water); after each estimated draw the raise grows by `adapt_step_c` if the agent's
outlet fell below T_min and shrinks by `adapt_target` x `adapt_step_c` if HC's did, within
[`adapt_min_c`, `adapt_max_c`], from `adapt_start_c` (or `raise_c`). The peak trigger keeps
`raise_c`: the pre-heating ahead of the month's peaks does not depend on the draws.

The draw's size (`volume_margin_c`, issue #24): a fixed raise holds the same heat before a 10 L
hand wash as before a 120 L bath. With `volume_margin_c` >= 0 the draw trigger, in the same hours
(those the forecast above calls for), heats while the tank as read now (T_b the bottom layer, mu
the top) could not deliver the largest litres any of the coming `draw_hours` hours took on one of
the last `draw_days` days with its last litre at or above T_min + volume_margin_c, instead of
while T_b < T_min + raise: one step of the plant's own two-layer model, element off, that hour's
litres drawn at once. A house of small draws then keeps a small margin, one of baths a
large one, from the volumes it draws every day rather than the few cold draws of a year. With
`peak_volume_margin_c` >= 0 the peak trigger, likewise, heats while the largest litres the coming
`peak_hours` took together on one of those days would take T_b under T_min +
peak_volume_margin_c (the backup H would then heat on the peak), instead of while
T_b < T_min + raise: a tank that rides through the peak hours on its own heat is left alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ewh_sim.comfort import ComfortBand, backup_action
from ewh_sim.tank import TankParams, TwoLayerTank, heat_capacity_j_per_k
from tariff_monitor.tariff import TariffParams

QUARTERS_PER_DAY = 96
HOUR_STEPS = 4
ADAPT_DRAW_L = 1.0  # an estimated draw of at least this many litres is a draw to the adaptive raise
PEAK_FLOOR_W = TariffParams().peak_floor_kw * 1000.0  # Eq. 1: a month's peak counts at least this


def tap_litres_drawn(t_mean_before_c, t_mean_after_c, u, tank: TankParams) -> np.ndarray:
    """Litres drawn at the tap (at tank.tap_c) over one step, from the heat balance of the whole
    tank: mean temperatures [C] at the step's start and end, the applied command u (0/1) with the
    element at its rated power. The loss uses the step's mean temperature and the tank's total
    UA; clipped at 0 (a reading's noise never makes a negative draw)."""
    before, after = np.asarray(t_mean_before_c, dtype=float), np.asarray(t_mean_after_c, dtype=float)
    c_j_per_k = heat_capacity_j_per_k(tank.volume_l)
    ua_w_per_k = tank.ua_top_w_per_k + tank.ua_bottom_w_per_k
    e_el_j = np.asarray(u, dtype=float) * tank.rated_power_w * tank.step_s
    e_loss_j = ua_w_per_k * (0.5 * (before + after) - tank.ambient_c) * tank.step_s
    e_draw_j = e_el_j - e_loss_j - c_j_per_k * (after - before)
    per_litre_j = heat_capacity_j_per_k(1.0) * (tank.tap_c - tank.inlet_c)
    return np.maximum(e_draw_j / per_litre_j, 0.0)


@dataclass(frozen=True)
class FloorParams:
    """PPOConfig.comfort_floor_raise_c / _draw_l / _guard_kw / _peak_hours / _draw_days / _day_ago /
    _draw_hours / _preempt_c / _adapt_step_c / _adapt_target / _adapt_min_c / _adapt_max_c /
    _adapt_start_c / _volume_margin_c / _peak_volume_margin_c."""

    raise_c: float = 0.0       # K above T_min; 0 switches the floor off
    draw_l: float = 20.0       # tap litres the coming hour drew (mean over draw_days) that call for the floor
    guard_kw: float = np.inf   # no floor heating for draws in a step whose net household load exceeds this
    peak_hours: int = 0        # heat ahead of these coming hours' peaks a day ago (0: off; module doc)
    draw_days: int = 1         # days of estimated draws the forecast averages (1: a day ago)
    day_ago: bool = False      # a day ago's litres of the coming hour call for the floor too
    draw_hours: int = 1        # the coming hours whose draws call for the floor (each hour alone)
    preempt_c: float = 0.0     # K above T_min under which it heats wherever that tops no peak (0: off)
    adapt_step_c: float = 0.0  # K the draw trigger's raise moves per cold draw, own or HC's (0: fixed raise)
    adapt_target: float = 1.0  # the agent's cold draws aimed at, per cold draw of HC's
    adapt_min_c: float = 0.0   # K: the adaptive raise's range
    adapt_max_c: float = 12.0
    adapt_start_c: float = -1.0  # K: the draw trigger's first raise (< 0: raise_c)
    volume_margin_c: float = -1.0  # K: heat for the largest recent draw at T_min + this (< 0: off; module doc)
    peak_volume_margin_c: float = -1.0  # K: ride the peak hours' largest recent draws on T_b >= T_min + this

    @property
    def draw_start_c(self) -> float:
        """The draw trigger's raise at the start [K]: adapt_start_c with the adaptive raise."""
        return self.adapt_start_c if self.adapt_step_c > 0 and self.adapt_start_c >= 0 else self.raise_c


class ComfortFloor:
    """The floor's state for N houses: the last draw_days days' estimated tap draws, per step.

    Steps are numbered by the caller (the trainer's step counter, the node's stamp / step_s): a
    slot holds the estimate of one numbered step, so a gap in the readings leaves holes (read as
    no draw) instead of shifting the day."""

    def __init__(self, n: int, params: FloorParams, tank: TankParams = TankParams(),
                 band: ComfortBand = ComfortBand()) -> None:
        if params.draw_days < 1:
            raise ValueError(f"the comfort floor's draw_days must be >= 1, got {params.draw_days}")
        if params.preempt_c > 0 and params.peak_hours == 0:
            raise ValueError("the comfort floor's preempt_c needs peak_hours > 0 (the month's peak it keeps under)")
        if not 1 <= params.draw_hours <= 12:
            raise ValueError(f"the comfort floor's draw_hours must be 1..12, got {params.draw_hours}")
        if params.adapt_step_c < 0 or (params.adapt_step_c > 0 and
                                       not 0 <= params.adapt_min_c <= params.draw_start_c <= params.adapt_max_c):
            raise ValueError("the comfort floor's adaptive raise needs adapt_step_c >= 0 and 0 <= adapt_min_c "
                             f"<= its start <= adapt_max_c, got {params.adapt_step_c}, {params.adapt_min_c}, "
                             f"{params.draw_start_c}, {params.adapt_max_c}")
        if params.peak_volume_margin_c >= 0 and params.peak_hours == 0:
            raise ValueError("the comfort floor's peak_volume_margin_c needs peak_hours > 0")
        if params.volume_margin_c >= 0 and params.adapt_step_c > 0:
            raise ValueError("the comfort floor's volume_margin_c and adapt_step_c both set the draw trigger: "
                             "choose one")
        self.params, self.tank, self.band = params, tank, band
        self.slots = QUARTERS_PER_DAY * params.draw_days
        self.drawn_l = np.zeros((n, self.slots))                     # slot step % slots
        self.slot_step = np.full(self.slots, -1, dtype=np.int64)     # the step each slot holds
        self.last_mu_c = np.full(n, np.nan)        # mu at the last observed step's start
        self.step = -1                             # that step's number: the step about to run
        # peak_hours: each step's observed net load (slot step % 96), the month's peak so far
        self.net_w = np.zeros((n, QUARTERS_PER_DAY))
        self.net_step = np.full(QUARTERS_PER_DAY, -1, dtype=np.int64)
        self.month_peak_w = np.zeros(n)
        self.month = np.full(n, -1, dtype=np.int64)  # each house's local month (year * 12 + month - 1) of `step`
        # adapt_step_c: the draw trigger's raise per house, T_b at the last step's start, HC's tank
        self.draw_raise_c = np.full(n, params.draw_start_c)
        self.last_tb_c = np.full(n, np.nan)
        if params.adapt_step_c > 0 or params.volume_margin_c >= 0 or params.peak_volume_margin_c >= 0:
            self.own = TwoLayerTank(tank, n=n)
        if params.adapt_step_c > 0:
            self.hc = TwoLayerTank(tank, n=n)
            self.hc_u = np.zeros(n, dtype=np.int8)

    def observe(self, step: int, t_mean_c, u_prev, net_load_w=None, month=-1, t_backup_c=None) -> None:
        """The readings at the start of step `step`: mu now and the command applied during the step
        before (its draw is estimated only if that step's start was observed too); with peak_hours
        also this step's net load P_D - P_PV [W] and its local month (mdp.month_calendar's key);
        with adapt_step_c also T_b now [C]."""
        p = self.params
        if p.raise_c <= 0:
            return
        mu = np.asarray(t_mean_c, dtype=float)
        previous = step - 1 == self.step
        if previous:
            slot = (step - 1) % self.slots
            self.drawn_l[:, slot] = np.nan_to_num(tap_litres_drawn(self.last_mu_c, mu, u_prev, self.tank))
            self.slot_step[slot] = step - 1
            if p.adapt_step_c > 0:
                self._adapt(self.drawn_l[:, slot], u_prev)
        if p.peak_hours > 0:
            if net_load_w is None:
                raise ValueError("the comfort floor's peak_hours needs each step's net load and month")
            if previous:  # the step just past: its net load with the element as commanded (Eq. 5)
                offtake_w = self.net_w[:, (step - 1) % QUARTERS_PER_DAY] \
                    + np.asarray(u_prev, dtype=float) * self.tank.rated_power_w
                self.month_peak_w = np.maximum(self.month_peak_w, offtake_w)
            month = np.broadcast_to(np.asarray(month, dtype=np.int64), self.month.shape)
            self.month_peak_w = np.where(month == self.month, self.month_peak_w, 0.0)
            self.month = month.copy()
            self.net_w[:, step % QUARTERS_PER_DAY] = np.asarray(net_load_w, dtype=float)
            self.net_step[step % QUARTERS_PER_DAY] = step
        self.last_mu_c, self.step = mu.copy(), step
        if p.adapt_step_c > 0:
            if t_backup_c is None:
                raise ValueError("the comfort floor's adapt_step_c needs T_b with each reading")
            first = np.isnan(self.last_tb_c).all()
            self.last_tb_c = np.asarray(t_backup_c, dtype=float).copy()
            if first:  # HC's tank starts where the agent's is at the first reading
                self._set_layers(self.hc, mu, self.last_tb_c)

    def _set_layers(self, tank: TwoLayerTank, t_mean_c, t_backup_c) -> None:
        """A model tank at the readings: T_b is the bottom layer, mu gives the top (ewh_sim.tank)."""
        f = self.tank.top_volume_fraction
        tank.t_bottom_c = np.array(t_backup_c, dtype=float)
        tank.t_top_c = (np.asarray(t_mean_c, dtype=float) - (1.0 - f) * tank.t_bottom_c) / f

    def _adapt(self, litres, u_prev) -> None:
        """The step just past drew `litres` (estimated): run it through the agent's tank (from the
        last readings, the command it had) and HC's (Eq. 10 on HC's own T_b), and move the raise."""
        p, t_min = self.params, self.band.t_min_c
        litres = np.minimum(litres, self.tank.max_draw_l_per_step)
        self._set_layers(self.own, self.last_mu_c, self.last_tb_c)
        own_out = self.own.step(np.asarray(u_prev, dtype=np.int8), litres).t_outlet_c
        self.hc_u = backup_action(self.hc.t_backup_c, self.hc_u, self.band)
        hc_out = self.hc.step(self.hc_u, litres).t_outlet_c
        drew = litres >= ADAPT_DRAW_L
        own_cold = drew & (own_out < t_min)
        hc_cold = drew & (hc_out < t_min)
        moved = self.draw_raise_c + p.adapt_step_c * (own_cold - p.adapt_target * hc_cold)
        self.draw_raise_c = np.clip(moved, p.adapt_min_c, p.adapt_max_c)

    def expected_l(self) -> np.ndarray:
        """Tap litres of the coming hour, the mean over the last draw_days days: steps k-96d ..
        k-96d+3 for the step k about to run, d = 1 .. draw_days (a step not observed counts as no
        draw); with day_ago the larger of that mean and the d = 1 hour's own litres. With
        draw_hours H, the largest such figure of the coming H hours (hour h: steps k-96d+4h ..)."""
        p = self.params
        best = np.full(self.drawn_l.shape[0], -np.inf)
        for h in range(p.draw_hours):
            steps = self._hour_steps(h)
            hour = self._litres(steps.ravel()) / p.draw_days
            if p.day_ago:
                hour = np.maximum(hour, self._litres(steps[0]))
            best = np.maximum(best, hour)
        return best

    def largest_l(self) -> np.ndarray:
        """The largest tap litres one of the coming draw_hours hours took on one of the last
        draw_days days (the hours and days of expected_l)."""
        return np.max([self._litres(day) for h in range(self.params.draw_hours) for day in self._hour_steps(h)],
                      axis=0)

    def _hour_steps(self, h: int) -> np.ndarray:
        """Hour h of the coming ones on each of the last draw_days days, (draw_days, 4): row d-1
        holds steps k-96d+4h .. k-96d+4h+3 for the step k about to run."""
        days = np.arange(1, self.params.draw_days + 1)
        return self.step + HOUR_STEPS * h - QUARTERS_PER_DAY * days[:, None] + np.arange(HOUR_STEPS)

    def window_l(self) -> np.ndarray:
        """The largest tap litres the coming peak_hours hours took together on one of the last
        draw_days days (day d: steps k-96d .. k-96d+4 peak_hours-1 for the step k about to run)."""
        p = self.params
        window = HOUR_STEPS * p.peak_hours
        return np.max([self._litres(self.step - QUARTERS_PER_DAY * d + np.arange(window))
                       for d in range(1, p.draw_days + 1)], axis=0)

    def short_of(self, litres, t_backup_c) -> np.ndarray:
        """True where the tank as read now (the last mu, T_b) could not deliver `litres` at the
        tap with its last litre at or above T_min + volume_margin_c: the top layer after the
        litres drawn in one step, element off, is under it. (The step's outlet, a mean over the
        draw, would pass an hour whose later steps run cold when it draws over several.)"""
        return self._after_draw(litres, t_backup_c).t_top_c < self.band.t_min_c + self.params.volume_margin_c

    def backup_after(self, litres, t_backup_c) -> np.ndarray:
        """True where the tank as read now would, after `litres` drawn with the element off, have
        T_b below T_min + peak_volume_margin_c: the backup H (Eq. 10) would then heat."""
        return self._after_draw(litres, t_backup_c).t_bottom_c < self.band.t_min_c + self.params.peak_volume_margin_c

    def _after_draw(self, litres, t_backup_c) -> TwoLayerTank:
        """The model tank set at the readings (the last mu, T_b), after `litres` drawn at the tap
        in one step with the element off."""
        litres = np.minimum(np.asarray(litres, dtype=float), self.tank.max_draw_l_per_step)
        self._set_layers(self.own, self.last_mu_c, t_backup_c)
        self.own.step(np.zeros(len(litres), dtype=np.int8), litres)
        return self.own

    def _litres(self, steps: np.ndarray) -> np.ndarray:
        """The estimated litres of these steps, summed (one not held counts as no draw)."""
        slots = steps % self.slots
        total = np.zeros(self.drawn_l.shape[0])
        for slot in slots[self.slot_step[slots] == steps]:   # in order: the fleet kernel adds alike
            total += self.drawn_l[:, slot]
        return total

    def peak_ahead_w(self) -> np.ndarray:
        """The highest net load [W] of the coming peak_hours a day ago (steps k-95 .. k-96+4h for
        the step k about to run; -inf where none was observed)."""
        steps = self.step - QUARTERS_PER_DAY + 1 + np.arange(self.params.peak_hours * HOUR_STEPS)
        slots = steps % QUARTERS_PER_DAY
        held = slots[self.net_step[slots] == steps]
        if held.size == 0:
            return np.full(self.net_w.shape[0], -np.inf)
        return self.net_w[:, held].max(axis=1)

    def u(self, t_backup_c, t_min_c: float, net_load_w) -> np.ndarray:
        """1 where the floor asks for heat this step (ORed into the policy's proposal; the backup H
        of Eq. 10 keeps the last word), else 0; int8, one per house. Call after observe()."""
        p = self.params
        if p.raise_c <= 0:
            return np.zeros(self.drawn_l.shape[0], dtype=np.int8)
        t_b = np.asarray(t_backup_c, dtype=float)
        net = np.asarray(net_load_w, dtype=float)
        short = self.short_of(self.largest_l(), t_b) if p.volume_margin_c >= 0 else t_b < t_min_c + self.draw_raise_c
        heat = short & (net <= p.guard_kw * 1000.0) & (self.expected_l() >= p.draw_l)
        if p.peak_hours == 0:
            return heat.astype(np.int8)
        level_w = np.maximum(self.month_peak_w, PEAK_FLOOR_W)
        element_w = self.tank.rated_power_w
        fits = net + element_w <= level_w           # heating now does not top the month's peak
        low = self.backup_after(self.window_l(), t_b) if p.peak_volume_margin_c >= 0 else t_b < t_min_c + p.raise_c
        heat |= low & fits & (self.peak_ahead_w() + element_w > level_w)
        if p.preempt_c > 0:  # ahead of the backup H, which would heat soon, wherever the load is then
            heat |= fits & (t_b < t_min_c + p.preempt_c)
        return heat.astype(np.int8)

    def get_state(self) -> dict[str, np.ndarray]:
        out = {"drawn_l": self.drawn_l.copy(), "slot_step": self.slot_step.copy(),
               "last_mu_c": self.last_mu_c.copy(), "step": np.array([self.step], dtype=np.int64)}
        if self.params.peak_hours > 0:
            out.update(net_w=self.net_w.copy(), net_step=self.net_step.copy(),
                       month_peak_w=self.month_peak_w.copy(), month=self.month.copy())
        if self.params.adapt_step_c > 0:
            out.update(draw_raise_c=self.draw_raise_c.copy(), last_tb_c=self.last_tb_c.copy(),
                       hc_top_c=self.hc.t_top_c.copy(), hc_bottom_c=self.hc.t_bottom_c.copy(),
                       hc_u=self.hc_u.copy())
        return out

    def set_state(self, saved: dict[str, np.ndarray]) -> None:
        if tuple(saved["drawn_l"].shape) != self.drawn_l.shape:
            raise ValueError(f"comfort floor state drawn_l has shape {tuple(saved['drawn_l'].shape)}, "
                             f"this one needs {self.drawn_l.shape}")
        self.drawn_l = np.array(saved["drawn_l"], dtype=float)
        self.slot_step = np.array(saved["slot_step"], dtype=np.int64)
        self.last_mu_c = np.array(saved["last_mu_c"], dtype=float)
        self.step = int(saved["step"][0])
        if self.params.peak_hours > 0:
            self.net_w = np.array(saved["net_w"], dtype=float)
            self.net_step = np.array(saved["net_step"], dtype=np.int64)
            self.month_peak_w = np.array(saved["month_peak_w"], dtype=float)
            self.month = np.array(saved["month"], dtype=np.int64)
        if self.params.adapt_step_c > 0:
            self.draw_raise_c = np.array(saved["draw_raise_c"], dtype=float)
            self.last_tb_c = np.array(saved["last_tb_c"], dtype=float)
            self.hc.t_top_c = np.array(saved["hc_top_c"], dtype=float)
            self.hc.t_bottom_c = np.array(saved["hc_bottom_c"], dtype=float)
            self.hc_u = np.array(saved["hc_u"], dtype=np.int8)
