"""The linear tank model the optimum and the MPC plan with, calibrated on the two-layer plant.

The plant (ewh_sim.tank) is nonlinear: buoyancy mixes the layers, the tap's valve takes a
temperature-dependent volume. For planning, two linear states per step k suffice:

  T_k   mean tank temperature [C] (exact heat content, mu^T of Eq. 7),
  s_k   stratification [K]: top minus bottom layer, >= 0; the backup sensor T_b (mid-height,
        Eq. 10), in the model's bottom layer, reads T_b = T - f s with f the top layer's volume
        fraction.

  T_{k+1} = T_amb + a (T_k - T_amb) + (1 - a) / UA * (u_k P - E_d,k / dt)      (heat balance)
  s_{k+1} = max(0, r_k s_k + q_k - u_k P dt / C_bot)                          (Lindley)

A draw's cold inlet water enters the bottom layer; the hot water leaving the top is replaced by
bottom water (plug flow), so the bottom gives the share rho = (T_bot - T_in) / (T_top - T_in) =
1 - s / (T_top - T_in) of the draw's heat at first, less as it cools during the step (its excess
over the inlet decays as exp(-x), x the drawn hot volume over the bottom volume): the bottom
layer falls by (T_bot - T_in)(1 - exp(-x)) = E_d / C_bot rho phi(x), phi(x) = (1 - exp(-x)) / x.
Both rho and phi fall as T_top - T_in grows, and no layer is hotter than the cut-out, so with
D = T_cutout - T_in, x_k = E_d,k / (C_bot D) and phi_k = phi(x_k) the model's T_b drop
E_d / C_bot phi_k (1 - s / D) is never smaller than the plant's. Written on s (T exact):

  r_k = max(0, 1 - phi_k x_k / f),   q_k = E_d,k / C_bot (phi_k - (1 - f)) / f

(a draw into a stratified tank lowers T_b less than into a mixed one). Heating warms the bottom
layer first and mixes the tank once it is no colder than the top. E_d = litres at the tap x c
(tap_c - inlet_c) is exact while the top is hot enough for the tap. In a linear programme the
max is written s_{k+1} >= both terms: any feasible s is an upper bound on the true
stratification, so the constraint T_b >= T_min on T - f s stays safe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ewh_sim.tank import TankParams, heat_capacity_j_per_k


@dataclass(frozen=True)
class TankModel:
    """The linear two-state model of one tank, every figure derived from its TankParams (the one
    source of the heater's parameters; units in the names)."""

    params: TankParams = TankParams()

    @classmethod
    def from_params(cls, params: TankParams = TankParams()) -> "TankModel":
        return cls(params)

    @cached_property
    def c_tot_j_per_k(self) -> float:
        return heat_capacity_j_per_k(self.params.volume_l)

    @cached_property
    def c_bot_j_per_k(self) -> float:
        return heat_capacity_j_per_k(self.params.bottom_volume_l)

    @cached_property
    def f_top(self) -> float:
        return self.params.top_volume_fraction

    @cached_property
    def ua_w_per_k(self) -> float:
        return self.params.ua_top_w_per_k + self.params.ua_bottom_w_per_k

    @cached_property
    def ambient_c(self) -> float:
        return self.params.ambient_c

    @cached_property
    def inlet_c(self) -> float:
        return self.params.inlet_c

    @cached_property
    def tap_c(self) -> float:
        return self.params.tap_c

    @cached_property
    def p_w(self) -> float:
        return self.params.rated_power_w

    @cached_property
    def step_s(self) -> float:
        return self.params.step_s

    @cached_property
    def max_draw_l_per_step(self) -> float:
        return self.params.max_draw_l_per_step

    @cached_property
    def a(self) -> float:
        """Per-step decay of T - T_amb without heating or draws."""
        return math.exp(-self.ua_w_per_k * self.step_s / self.c_tot_j_per_k)

    @cached_property
    def gain_k_per_w(self) -> float:
        """Rise of T at the end of a step per W of constant net heat input over the step."""
        return (1.0 - self.a) / self.ua_w_per_k

    @cached_property
    def heat_rise_k(self) -> float:
        """Rise of the mean temperature from one step of full heating (losses aside)."""
        return self.p_w * self.gain_k_per_w

    def draw_energy_j(self, draw_l) -> np.ndarray:
        """Heat a draw of `draw_l` litres at the tap takes out of the tank (relative to inlet water)."""
        draw = np.asarray(draw_l, dtype=float)
        too_big = np.flatnonzero(draw > self.max_draw_l_per_step + 1e-9)
        if too_big.size:
            k = int(too_big[0])
            raise ValueError(f"draw_l[{k}] = {draw.flat[k]:g} L exceeds what the tank can deliver in "
                             f"one step ({self.max_draw_l_per_step:g} L): comfort is infeasible")
        return draw * heat_capacity_j_per_k(1.0) * (self.tap_c - self.inlet_c)

    @cached_property
    def draw_span_k(self) -> float:
        """D: the largest top-minus-inlet difference (no layer is hotter than the cut-out)."""
        return self.params.cutout_c - self.inlet_c

    def _draw_x_phi(self, e_draw_j) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(e_draw_j, dtype=float) / (self.c_bot_j_per_k * self.draw_span_k)
        phi = np.where(x > 1e-12, -np.expm1(-x) / np.maximum(x, 1e-12), 1.0)
        return x, phi

    def strat_keep(self, e_draw_j) -> np.ndarray:
        """r_k: the share of the stratification a step's draw leaves (module docstring)."""
        x, phi = self._draw_x_phi(e_draw_j)
        return np.maximum(0.0, 1.0 - phi * x / self.f_top)

    def strat_draw_k(self, e_draw_j) -> np.ndarray:
        """q_k [K]: the stratification a step's draw adds to a mixed tank (module docstring)."""
        x, phi = self._draw_x_phi(e_draw_j)
        return np.asarray(e_draw_j, dtype=float) / self.c_bot_j_per_k * (phi - (1.0 - self.f_top)) / self.f_top

    def strat_next(self, s_k, e_draw_j, p_el_w) -> np.ndarray:
        """s_{k+1} from s_k, the step's draw heat and the element's mean power."""
        return np.maximum(0.0, self.strat_keep(e_draw_j) * np.asarray(s_k, dtype=float)
                          + self.strat_draw_k(e_draw_j)
                          - np.asarray(p_el_w, dtype=float) * self.step_s / self.c_bot_j_per_k)

    def draw_l_from_energy(self, e_draw_j) -> np.ndarray:
        return np.asarray(e_draw_j, dtype=float) / (heat_capacity_j_per_k(1.0) * (self.tap_c - self.inlet_c))

    def simulate(self, t0_c: float, s0_k: float, u, e_draw_j) -> tuple[np.ndarray, np.ndarray]:
        """(T, s) at the start of steps 0..N under commands u and draw heat e_draw_j (length N)."""
        u = np.asarray(u, dtype=float)
        e = np.asarray(e_draw_j, dtype=float)
        t = np.empty(u.size + 1)
        s = np.empty(u.size + 1)
        t[0], s[0] = t0_c, s0_k
        a, g = self.a, self.gain_k_per_w
        keep, add = self.strat_keep(e), self.strat_draw_k(e)
        heat = self.p_w * self.step_s / self.c_bot_j_per_k
        for k in range(u.size):
            t[k + 1] = self.ambient_c + a * (t[k] - self.ambient_c) + g * (u[k] * self.p_w - e[k] / self.step_s)
            s[k + 1] = max(0.0, keep[k] * s[k] + add[k] - u[k] * heat)
        return t, s

    def backup_c(self, t_c, s_k):
        """The backup sensor's reading T_b = T - f s (Eq. 10's input)."""
        return np.asarray(t_c) - self.f_top * np.asarray(s_k)

    def state_from_readings(self, t_backup_c: float, t_mean_c: float) -> tuple[float, float]:
        """(T, s) from the two readings every controller gets: T = mu^T, s = (mu^T - T_b) / f."""
        return t_mean_c, max(0.0, (t_mean_c - t_backup_c) / self.f_top)

    def estimate_draw_j(self, t_prev_c: float, t_now_c: float, p_el_w: float) -> float:
        """Heat drawn over the last step from the heat balance of two mean-temperature readings and
        the element's mean power (on a real heater: the measured power, else u x rated power)."""
        expected = self.ambient_c + self.a * (t_prev_c - self.ambient_c) + self.gain_k_per_w * p_el_w
        return max(0.0, (expected - t_now_c) / self.gain_k_per_w * self.step_s)
