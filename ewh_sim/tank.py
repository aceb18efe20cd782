"""Two-layer electric water heater (EWH) model, vectorised over N tanks.

The paper (Sec. 2.2) uses a two-layer model built on the heat-balance equations (details in
Peirelinck et al. 2020, "Domain randomization for demand response of an electric water heater").
Layers here follow the usual two-node convention (NREL OCHRE, GridLAB-D): the top layer holds
1/3 of the volume, the bottom layer 2/3 and the heating element. Per layer i with heat capacity
C_i = rho * c_p * V_i [J/K]:

    C_top dT_top/dt = m_dot c_p (T_bot - T_top)                     - UA_top (T_top - T_amb)
    C_bot dT_bot/dt = m_dot c_p (T_in  - T_bot) + P_el               - UA_bot (T_bot - T_amb)

Hot water leaves at the top (only as much as the tap's mixing valve needs to reach `tap_c`) and
is replaced by inlet water at the bottom (plug flow), the element
heats the bottom layer, and when the bottom layer becomes warmer than the top (heating, or a cold
top after a draw) buoyancy mixes the two. Each 15-min control step is integrated in substeps:
the draw is moved as an exact volume exchange, heating and standby loss are integrated exactly
per layer (exponential solution of the linear ODE), then inversions are mixed. Every substep's
energy terms are computed independently, so `StepResult` lets a caller check the balance
dU = E_el - E_loss - E_draw to round-off.

The backup sensor T_b sits at mid-height (Sec. 2.2, Eq. 10), which lies in the bottom layer.
An independent safety cut-out (the heater's own thermostat at the element) switches the element
off within a step whenever the bottom layer has reached `cutout_c`, whatever the controller asks.

The step runs as one compiled call (ewh_sim.tank_kernel, numba). A debug mode checks the balance
at run time, as NREL OCHRE's water model does: with `check_energy=True` (or EWH_CHECK_ENERGY=1 in
the environment) every step compares the change of heat content with E_el - E_loss - E_draw and
raises EnergyBalanceError naming the step, the tank and the imbalance in J.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

WATER_DENSITY_KG_PER_L = 0.988  # at about 50 C
WATER_HEAT_CAPACITY_J_PER_KGK = 4181.0
# Debug-mode tolerance on |dU - (E_el - E_loss - E_draw)| per step, relative to the heat content
# (relative to 0 C water): round-off is about 1e-15 of it, a 1 W error for one substep about 1e-6.
ENERGY_TOLERANCE_REL = 1e-9
CHECK_ENERGY_ENV = "EWH_CHECK_ENERGY"
_SCALARS = frozenset((float, int, bool, np.float64, np.int64, np.int8))  # step() fills N with one


@dataclass(frozen=True)
class TankParams:
    """Physical parameters of one EWH, SI-ish units in the names.

    Defaults describe a common Belgian 200 L wall heater: 2.4 kW element, 1.2 m high; U chosen so
    the standby loss at 55 C in an 18 C room is about 1.7 kWh/day, in line with EU energy label
    class C (EU 812/2013 standing loss limit S <= 16.66 + 8.33 V^0.4 W, about 86 W at 45 K).
    Inlet 10 C is the Flemish mains-water annual mean. Draws are litres at the tap, mixed by a
    thermostatic valve to tap_c = 40 C (shower temperature) from tank and inlet water; set tap_c
    to 100 to take every drawn litre from the tank.
    """

    volume_l: float = 200.0
    rated_power_w: float = 2400.0
    height_m: float = 1.2
    u_w_per_m2k: float = 0.9
    top_volume_fraction: float = 1.0 / 3.0
    inlet_c: float = 10.0
    tap_c: float = 40.0
    ambient_c: float = 18.0
    cutout_c: float = 65.0
    step_s: float = 900.0
    substep_s: float = 60.0

    def __post_init__(self) -> None:
        positive = ("volume_l", "rated_power_w", "height_m", "u_w_per_m2k", "step_s", "substep_s")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"tank parameter {name} must be a finite number > 0, got {value!r}")
        for name in ("inlet_c", "ambient_c", "cutout_c", "tap_c"):
            value = getattr(self, name)
            if not (math.isfinite(value) and -20.0 <= value <= 100.0):
                raise ValueError(f"tank parameter {name} must be within [-20, 100] C, got {value!r}")
        if self.tap_c <= self.inlet_c:
            raise ValueError(f"tank parameter tap_c ({self.tap_c}) must be above inlet_c ({self.inlet_c})")
        if not 0.0 < self.top_volume_fraction < 1.0:
            raise ValueError(
                f"tank parameter top_volume_fraction must be in (0, 1), got {self.top_volume_fraction!r}")
        n_sub = self.step_s / self.substep_s
        if abs(n_sub - round(n_sub)) > 1e-9:
            raise ValueError(
                f"tank parameter substep_s ({self.substep_s}) must divide step_s ({self.step_s})")

    @property
    def n_substeps(self) -> int:
        return int(round(self.step_s / self.substep_s))

    @property
    def diameter_m(self) -> float:
        """Inner diameter of a cylinder of `volume_l` and `height_m`."""
        return math.sqrt(4.0 * self.volume_l / 1000.0 / (math.pi * self.height_m))

    @property
    def top_volume_l(self) -> float:
        return self.volume_l * self.top_volume_fraction

    @property
    def bottom_volume_l(self) -> float:
        return self.volume_l - self.top_volume_l

    @property
    def ua_top_w_per_k(self) -> float:
        """Loss coefficient of the top layer: its share of the side plus the lid."""
        d = self.diameter_m
        side = math.pi * d * self.height_m * self.top_volume_fraction
        return self.u_w_per_m2k * (side + math.pi * d * d / 4.0)

    @property
    def ua_bottom_w_per_k(self) -> float:
        """Loss coefficient of the bottom layer: its share of the side plus the base."""
        d = self.diameter_m
        side = math.pi * d * self.height_m * (1.0 - self.top_volume_fraction)
        return self.u_w_per_m2k * (side + math.pi * d * d / 4.0)

    @property
    def max_draw_l_per_step(self) -> float:
        """Largest draw one step can take: one substep may move at most the top layer's volume."""
        return self.top_volume_l * self.n_substeps


def heat_capacity_j_per_k(volume_l: float) -> float:
    return volume_l * WATER_DENSITY_KG_PER_L * WATER_HEAT_CAPACITY_J_PER_KGK


@dataclass(frozen=True)
class StepResult:
    """What one control step did, per tank (arrays of shape (N,))."""

    p_el_w: np.ndarray        # mean electric power over the step
    e_el_j: np.ndarray        # electric energy into the element
    e_loss_j: np.ndarray      # standby heat loss to ambient
    e_draw_j: np.ndarray      # heat carried away by the drawn water, relative to inlet water
    t_outlet_c: np.ndarray    # water leaving the tank, before the tap's mixing (NaN without draw)
    cutout: np.ndarray        # True where the safety cut-out held the element off in some substep


class EnergyBalanceError(RuntimeError):
    """A step whose heat balance dU = E_el - E_loss - E_draw does not close (debug mode)."""


def _check_energy_from_env() -> bool:
    value = os.environ.get(CHECK_ENERGY_ENV, "")
    if value not in ("", "0", "1"):
        raise ValueError(f"{CHECK_ENERGY_ENV} must be 0 or 1, got {value!r}")
    return value == "1"


class TwoLayerTank:
    """N independent two-layer tanks stepped together; state in `t_top_c`, `t_bottom_c`."""

    def __init__(self, params: TankParams = TankParams(), n: int = 1, t_init_c: float = 50.0,
                 check_energy: bool | None = None):
        if n < 1:
            raise ValueError(f"tank count n must be >= 1, got {n}")
        if not (math.isfinite(t_init_c) and 0.0 < t_init_c < 100.0):
            raise ValueError(f"tank parameter t_init_c must be within (0, 100) C, got {t_init_c!r}")
        # Imported here so that reading TankParams (the launcher) does not load numba and LLVM.
        from ewh_sim import tank_kernel

        self._kernel = tank_kernel
        self.params = params
        self.n = n
        self.check_energy = _check_energy_from_env() if check_energy is None else bool(check_energy)
        self.steps_done = 0  # steps run, for the debug mode's messages
        self._one = None  # step_one's buffers: command, draw and the results of one tank
        self.t_top_c = np.full(n, float(t_init_c))
        self.t_bottom_c = np.full(n, float(t_init_c))
        self._c_top = heat_capacity_j_per_k(params.top_volume_l)
        self._c_bot = heat_capacity_j_per_k(params.bottom_volume_l)
        # Exact solution of C dT/dt = P - UA (T - T_amb) over a substep dt, with tau = C / UA,
        # g = 1 - exp(-dt / tau) and D = T - T_amb, written to stay exact when UA is tiny:
        #   C (T' - T) = -C g D + P tau g,   E_loss = C g D + P (dt - tau g).
        dt = params.substep_s
        tau_top = self._c_top / params.ua_top_w_per_k
        tau_bot = self._c_bot / params.ua_bottom_w_per_k
        self._g_top = -math.expm1(-dt / tau_top)
        self._g_bot = -math.expm1(-dt / tau_bot)
        self._loss_top = self._c_top * self._g_top        # J/K: loss per substep per K above ambient
        self._loss_bot = self._c_bot * self._g_bot
        self._heat_bot = tau_bot * self._g_bot / self._c_bot  # K/W: bottom warming per W of element
        self._rest_bot = dt - tau_bot * self._g_bot         # s: element energy lost within the substep
        # Mixed temperature = volume-weighted mean (both layers hold water of the same c_p).
        self._f_top = self._c_top / (self._c_top + self._c_bot)
        self._f_bot = self._c_bot / (self._c_top + self._c_bot)
        coeffs = {"n_substeps": params.n_substeps, "inlet_c": params.inlet_c,
                  "tap_span_k": params.tap_c - params.inlet_c, "top_volume_l": params.top_volume_l,
                  "bottom_volume_l": params.bottom_volume_l, "ambient_c": params.ambient_c,
                  "cutout_c": params.cutout_c, "rated_power_w": params.rated_power_w,
                  "loss_top_j_per_k": self._loss_top, "loss_bottom_j_per_k": self._loss_bot,
                  "g_top": self._g_top, "g_bottom": self._g_bot, "heat_bottom_k_per_w": self._heat_bot,
                  "f_top": self._f_top, "f_bottom": self._f_bot, "substep_s": params.substep_s,
                  "rest_bottom_s": self._rest_bot, "step_s": params.step_s,
                  "heat_capacity_j_per_lk": heat_capacity_j_per_k(1.0),
                  "max_draw_l_per_step": params.max_draw_l_per_step}
        self._coeffs = np.array([coeffs[name] for name in tank_kernel.COEFFS], dtype=np.float64)

    def copy(self) -> TwoLayerTank:
        """An independent tank set in this one's state: a what-if run from here (the optimum's
        polish plays two schedules from one state)."""
        twin = TwoLayerTank(self.params, n=self.n, check_energy=self.check_energy)
        twin.t_top_c, twin.t_bottom_c = self.t_top_c.copy(), self.t_bottom_c.copy()
        return twin

    @property
    def coefficients(self) -> np.ndarray:
        """The kernel's coefficient vector (tank_kernel.COEFFS order), for callers that run
        tank_kernel.step_tanks themselves (the fleet's compiled year, one vector per tank size)."""
        return self._coeffs.copy()

    @property
    def t_backup_c(self) -> np.ndarray:
        """Backup sensor at mid-height (Eq. 10): inside the bottom layer."""
        return self.t_bottom_c.copy()

    @property
    def t_mean_c(self) -> np.ndarray:
        """Volume-weighted mean tank temperature, mu^T of Eq. 7."""
        f = self.params.top_volume_fraction
        return f * self.t_top_c + (1.0 - f) * self.t_bottom_c

    def temperatures(self, i: int) -> tuple[float, float, float, float]:
        """(T_top, T_bottom, T_b, mu) [C] of tank i as floats: t_backup_c and t_mean_c of one tank
        by the same float64 operations, without their arrays (the plant reads one tank a step)."""
        top, bottom = float(self.t_top_c[i]), float(self.t_bottom_c[i])
        f = self.params.top_volume_fraction
        return top, bottom, bottom, f * top + (1.0 - f) * bottom

    @property
    def heat_content_j(self) -> np.ndarray:
        """Sensible heat relative to 0 C water."""
        return self._c_top * self.t_top_c + self._c_bot * self.t_bottom_c

    def _per_tank(self, values) -> np.ndarray:
        """`values` as the kernel takes them: float64, shape (N,), contiguous."""
        if type(values) in _SCALARS:  # one value for all tanks (the plant's step): no broadcast
            return np.full(self.n, values, dtype=np.float64)
        a = np.asarray(values, dtype=np.float64)
        if a.shape != (self.n,):
            a = np.broadcast_to(a, (self.n,))
        return a if a.flags.c_contiguous else np.ascontiguousarray(a)

    def step(self, on, draw_l) -> StepResult:
        """Advance one control step with element command `on` (0/1) and `draw_l` litres drawn.

        The draw is spread evenly over the step. Draws above `max_draw_l_per_step` are refused:
        callers validate inputs (the plant node clips and logs) before they reach the physics.
        Per substep: 1. the tap's mixing valve takes just enough top water to reach tap_c (all of
        it when the top is no hotter than tap_c); plug flow: the volume leaves the top, the
        bottom's rises, inlet water enters the bottom. 2. The element heats the bottom layer
        unless the safety cut-out holds it off; standby loss of each layer. 3. Buoyancy: a warmer
        bottom layer mixes with the top (heat-conserving).
        """
        n, kernel = self.n, self._kernel
        on = self._per_tank(on)
        draw = self._per_tank(draw_l)
        t_top0 = self._per_tank(self.t_top_c)
        t_bot0 = self._per_tank(self.t_bottom_c)
        t_top, t_bot = np.empty(n), np.empty(n)
        p_el, e_el, e_loss, e_draw, t_outlet = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        cutout = np.empty(n, dtype=bool)
        status = kernel.step_tanks(t_top0, t_bot0, on, draw, self._coeffs, t_top, t_bot, p_el, e_el,
                                   e_loss, e_draw, t_outlet, cutout)
        if status != kernel.OK:
            self._refuse(status, on, draw)
        if self.check_energy:
            self._check_balance(t_top0, t_bot0, t_top, t_bot, e_el, e_loss, e_draw)
        self.t_top_c, self.t_bottom_c = t_top, t_bot
        self.steps_done += 1
        return StepResult(p_el_w=p_el, e_el_j=e_el, e_loss_j=e_loss, e_draw_j=e_draw,
                          t_outlet_c=t_outlet, cutout=cutout)

    def step_one(self, on: int, draw_l: float) -> tuple[float, float, float]:
        """step() of a single tank (n == 1) in scalars: (p_el_w, t_outlet_c, cutout as 0.0 or 1.0).

        The same kernel call, into result arrays kept between steps (the plant's step: it reads
        three floats of the result, and allocating and wrapping it cost twice the kernel's time).
        The state arrays are new ones, as after step(). The debug mode runs step() itself.
        """
        if self.n != 1:
            raise ValueError(f"step_one steps a single tank, this holds {self.n}")
        if self.check_energy:
            result = self.step(on, draw_l)
            return float(result.p_el_w[0]), float(result.t_outlet_c[0]), float(result.cutout[0])
        if self._one is None:
            self._one = (np.empty(1), np.empty(1), *(np.empty(1) for _ in range(5)),
                         np.empty(1, dtype=bool))
        on_a, draw_a, p_el, e_el, e_loss, e_draw, t_outlet, cutout = self._one
        on_a[0], draw_a[0] = on, draw_l
        t_top, t_bot = np.empty(1), np.empty(1)
        status = self._kernel.step_tanks(self._per_tank(self.t_top_c), self._per_tank(self.t_bottom_c),
                                         on_a, draw_a, self._coeffs, t_top, t_bot, p_el, e_el, e_loss,
                                         e_draw, t_outlet, cutout)
        if status != self._kernel.OK:
            self._refuse(status, on_a, draw_a)
        self.t_top_c, self.t_bottom_c = t_top, t_bot
        self.steps_done += 1
        return float(p_el[0]), float(t_outlet[0]), float(cutout[0])

    def _refuse(self, status: int, on: np.ndarray, draw: np.ndarray) -> None:
        """The error of a kernel status other than OK (the step changed nothing)."""
        if status == self._kernel.BAD_DRAW:
            raise ValueError(f"draw_l must be finite and within [0, "
                             f"{self.params.max_draw_l_per_step:g}] L per step, got {draw}")
        raise ValueError(f"element command must be 0 or 1, got {on}")

    def _check_balance(self, t_top0, t_bot0, t_top, t_bot, e_el, e_loss, e_draw) -> None:
        """Debug mode: raise EnergyBalanceError where dU and E_el - E_loss - E_draw differ."""
        u0 = self._c_top * t_top0 + self._c_bot * t_bot0
        du = self._c_top * t_top + self._c_bot * t_bot - u0
        imbalance = du - (e_el - e_loss - e_draw)
        tolerance = ENERGY_TOLERANCE_REL * np.abs(u0)
        bad = ~(np.abs(imbalance) <= tolerance)
        if bad.any():
            i = int(np.argmax(bad))
            raise EnergyBalanceError(
                f"tank energy balance does not close at step {self.steps_done} (tank {i} of {self.n}): "
                f"dU - (E_el - E_loss - E_draw) = {imbalance[i]:+.6g} J (dU {du[i]:+.6g} J, "
                f"E_el {e_el[i]:.6g} J, E_loss {e_loss[i]:.6g} J, E_draw {e_draw[i]:.6g} J; "
                f"tolerance {tolerance[i]:.3g} J)")
