"""MPC: every quarter, plan the next `horizon_h` hours as the optimum does and act on the first step.

Each decision solves the window programme of ewh_control.planning.problem (the linear tank model,
the energy terms and the month peak of Eq. 1-3) from the state the readings give (T = mu^T,
s = (mu^T - T_b) / f), with the month's peak so far as the free peak level, and proposes the
first step's u (the cheaper of u_0 = 0 and 1 where the LP's u_0 is fractional, then the peak
guard: no heating on top of an observed load that would set a new month peak when the tank can
wait; or the MILP's u_0 with `integer`); `decide` puts the backup H (Eq. 10) on top, as for
every controller. `replan_steps` > 1 re-solves less often and
plays the plan in between.

Forecasts (ewh_control.planning.forecasts): the current step's PV and load are observed; later
steps use
- PV: `pv_forecast` perfect (the house data, an oracle), persistence (the same quarter
  yesterday, as observed), clearsky (the installation's clear-sky PV x yesterday's clear-sky index);
- load and draws: `load_forecast` profile (weekday x quarter means of what this controller
  observed; draws estimated from the temperature readings and the applied command, planned at
  their mean + `draw_sigmas` standard deviations, each also `draw_lead_steps` quarters early: an
  unforeseen draw costs comfort) or perfect.
perfect and clearsky need `house` (a built-in house or a data file; clearsky: a shipped dataset).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import numpy as np

from ewh_control.control.decision import Observation
from ewh_control.planning.forecasts import Profile, PVHistory, weekday_quarter, weekday_quarters
from ewh_control.planning.highs import WarmLP
from ewh_control.planning.model import TankModel
from ewh_control.planning.problem import Window, local_months, plan
from ewh_sim.comfort import ComfortBand
from ewh_sim.tank import TankParams
from tariff_monitor.tariff import TariffParams

# The planning modules MPC runs (a cached MPC run's key, experiment.grid._mpc_path; the
# optimum's own, optimum.py, bound.py and polish.py, do not change it).
MPC_SOURCES = ("forecasts.py", "highs.py", "model.py", "mpc.py", "problem.py")
PV_FORECASTS = ("perfect", "persistence", "clearsky")
LOAD_FORECASTS = ("profile", "perfect")


class _State:
    """What the controller learns and remembers between decisions (mutable, behind a frozen API)."""

    def __init__(self) -> None:
        self.load = Profile()
        self.draw = Profile()
        self.pv = PVHistory()
        self.prev: Observation | None = None
        self.month = ""
        self.peak_kw = 0.0
        self.plan_u: np.ndarray | None = None
        self.plan_stamp_s = 0.0
        self.failed_plans = 0
        self.last_failure = ""
        self.warm = WarmLP()  # HiGHS kept warm from one window to the next


@dataclass(frozen=True)
class MPCController:
    """Rolling-horizon bill minimiser (see the module docstring); fields are its ROS parameters,
    but `band` and `tank`: the comfort band and the heater it plans for are the run's own (the
    agent node's ComfortBand and TankParams, ewh_control.agent.registry.make_controller), not copies.
    """

    name: ClassVar[str] = "mpc"
    horizon_h: float = 24.0
    replan_steps: int = 1
    pv_forecast: str = "persistence"
    load_forecast: str = "profile"
    house: str = ""
    margin_c: float = 2.0
    draw_sigmas: float = 1.0  # draws planned at their bin's mean + this many standard deviations
    draw_lead_steps: int = 1  # each step plans the largest draw of its bin and this many next (draws come early)
    integer: bool = False
    solver_time_limit_s: float = 5.0
    timezone: str = "Europe/Brussels"
    band: ComfortBand = field(default_factory=ComfortBand)
    tank: TankParams = field(default_factory=TankParams)

    def __post_init__(self) -> None:
        if not isinstance(self.band, ComfortBand) or not isinstance(self.tank, TankParams):
            raise ValueError(f"mpc needs band: ComfortBand and tank: TankParams, got "
                             f"{type(self.band).__name__}, {type(self.tank).__name__}")
        if self.pv_forecast not in PV_FORECASTS:
            raise ValueError(f"parameter pv_forecast must be one of {', '.join(PV_FORECASTS)}, "
                             f"got {self.pv_forecast!r}")
        if self.load_forecast not in LOAD_FORECASTS:
            raise ValueError(f"parameter load_forecast must be one of {', '.join(LOAD_FORECASTS)}, "
                             f"got {self.load_forecast!r}")
        steps = self.horizon_h * 3600.0 / self.tank.step_s
        if not (math.isfinite(steps) and 4 <= steps <= 7 * 86400 / self.tank.step_s):
            raise ValueError(f"parameter horizon_h must give 4 steps to 7 days, got {self.horizon_h!r} h")
        if isinstance(self.replan_steps, bool) or not isinstance(self.replan_steps, int) or self.replan_steps < 1:
            raise ValueError(f"parameter replan_steps must be an int >= 1, got {self.replan_steps!r}")
        if not (math.isfinite(self.margin_c) and self.margin_c >= 0):
            raise ValueError(f"parameter margin_c must be >= 0 K, got {self.margin_c!r}")
        if not (math.isfinite(self.draw_sigmas) and self.draw_sigmas >= 0):
            raise ValueError(f"parameter draw_sigmas must be >= 0, got {self.draw_sigmas!r}")
        if (isinstance(self.draw_lead_steps, bool) or not isinstance(self.draw_lead_steps, int)
                or not 0 <= self.draw_lead_steps <= 4):
            raise ValueError(f"parameter draw_lead_steps must be an int from 0 to 4, got {self.draw_lead_steps!r}")

        if not self.solver_time_limit_s > 0:
            raise ValueError(f"parameter solver_time_limit_s must be > 0 s, got {self.solver_time_limit_s!r}")
        try:
            tz = ZoneInfo(self.timezone)
        except (ZoneInfoNotFoundError, ValueError):
            raise ValueError(f"parameter timezone: unknown time zone {self.timezone!r}") from None
        data = clear = None
        if self.pv_forecast in ("perfect", "clearsky") or self.load_forecast == "perfect":
            if not self.house:
                raise ValueError(f"parameter house is needed for pv_forecast={self.pv_forecast!r}, "
                                 f"load_forecast={self.load_forecast!r}")
            from ewh_sim.importer import load_house

            data = load_house(self.house, days=0)
            if self.pv_forecast == "clearsky":
                from ewh_sim.datasets import clear_sky_pv_w

                try:
                    clear = clear_sky_pv_w(self.house)
                except (KeyError, ValueError, OSError) as err:
                    raise ValueError(f"parameter house: no clear-sky PV for {self.house!r} "
                                     f"(a shipped dataset is needed): {err}") from None
        for name, value in (("_tz", tz), ("_band", self.band), ("_model", TankModel.from_params(self.tank)),
                            ("_tariff", TariffParams(timezone=self.timezone)), ("_data", data),
                            ("_clear", clear), ("_state", _State()),
                            ("_steps", int(round(steps)))):
            object.__setattr__(self, name, value)

    # --- learning from observations ---

    def _index(self, stamp_s: float) -> int:
        """Step of the house data at stamp_s (perfect / clear-sky series)."""
        k = int(round((stamp_s - self._data.start_s) / self._data.step_s))
        if not 0 <= k < len(self._data):
            raise ValueError(f"stamp {stamp_s:.0f} is outside the data of house {self.house!r}")
        return k

    def _observe(self, obs: Observation) -> None:
        st, m = self._state, self._model
        weekday, quarter = weekday_quarter(obs.stamp_s, self._tz)
        if math.isfinite(obs.load_w):
            st.load.add(weekday, quarter, obs.load_w)
        if math.isfinite(obs.pv_w):
            clear = self._clear[self._index(obs.stamp_s)] if self._clear is not None else math.nan
            st.pv.add(_local_day(obs.stamp_s, self._tz), quarter, obs.pv_w, clear)
        prev = st.prev
        if prev is not None and 0 < obs.stamp_s - prev.stamp_s <= 1.5 * self.tank.step_s:
            p_w = obs.u_prev * m.p_w
            e = m.estimate_draw_j(prev.t_mean_c, obs.t_mean_c, p_w)
            pw, pq = weekday_quarter(prev.stamp_s, self._tz)
            st.draw.add(pw, pq, e)
            net_kw = (prev.load_w + p_w - prev.pv_w) / 1000.0
            month = _month_label(prev.stamp_s, self._tz)
            if month != st.month:
                st.month, st.peak_kw = month, 0.0
            if math.isfinite(net_kw):
                st.peak_kw = max(st.peak_kw, net_kw)
        st.prev = obs

    # --- the forecast window ---

    def window(self, obs: Observation) -> Window:
        """What the plan knows about the next `horizon_h` hours from `obs` on."""
        n = self._steps
        stamps = obs.stamp_s + self.tank.step_s * np.arange(n)
        weekday, quarter = weekday_quarters(stamps, self._tz)
        st = self._state
        if self.pv_forecast == "perfect" or self.load_forecast == "perfect" or self._clear is not None:
            k0 = self._index(obs.stamp_s)
            idx = np.minimum(k0 + np.arange(n), len(self._data) - 1)
        if self.pv_forecast == "perfect":
            pv = self._data.pv_w[idx].copy()
        elif self.pv_forecast == "clearsky":
            pv = self._clear[idx] * st.pv.index
        else:
            pv = st.pv.persistence(quarter)
        if self.load_forecast == "perfect":
            load = self._data.load_w[idx].copy()
            e_draw = self._model.draw_energy_j(np.minimum(self._data.draw_l[idx], self._model.max_draw_l_per_step))
        else:
            load = st.load.predict(weekday, quarter)
            # each step plans the largest draw of its own bin and the next `draw_lead_steps`: a draw
            # that comes a quarter before its usual time otherwise finds the tank at its floor,
            # and H heats whatever the load
            lead = self.draw_lead_steps
            if lead:
                weekday, quarter = weekday_quarters(obs.stamp_s + self.tank.step_s * np.arange(n + lead), self._tz)
            ahead = st.draw.predict(weekday, quarter, self.draw_sigmas)
            e_draw = np.max([ahead[i:i + n] for i in range(lead + 1)], axis=0)
        if math.isfinite(obs.pv_w):
            pv[0] = obs.pv_w
        if math.isfinite(obs.load_w):
            load[0] = obs.load_w
        first_label = _month_label(float(stamps[0]), self._tz)
        if first_label == _month_label(float(stamps[-1]), self._tz):
            month, labels = np.zeros(n, dtype=int), [first_label]
        else:
            month, labels, _ = local_months(stamps, self.timezone)
        floor = np.full(len(labels), self._tariff.peak_floor_kw)
        if labels[0] == st.month:
            floor[0] = max(floor[0], st.peak_kw)
        weight = np.full(len(labels), self._tariff.capacity_price_eur_per_kw_year / 12.0)
        return Window(pv_w=pv, load_w=load, e_draw_j=e_draw, month=month,
                      peak_weight_eur_per_kw=weight, peak_floor_kw=floor)

    def act(self, obs: Observation) -> int:
        self._observe(obs)
        st = self._state
        age = -1 if st.plan_u is None else int(round((obs.stamp_s - st.plan_stamp_s) / self.tank.step_s))
        if not 0 <= age < min(self.replan_steps, len(st.plan_u) if st.plan_u is not None else 0):
            t, s = self._model.state_from_readings(obs.t_backup_c, obs.t_mean_c)
            try:
                window = self.window(obs)
                result = plan(self._model, window, t, s, self._band, self._tariff,
                              margin_c=self.margin_c, integer=self.integer,
                              time_limit_s=self.solver_time_limit_s, warm=st.warm)
                if not self.integer and 1e-6 < result.u[0] < 1.0 - 1e-6:
                    result = self._binary_first(window, t, s, result)
                if not self.integer and result.u[0] >= 0.5:
                    result = self._peak_guard(window, t, s, result)
            except (ValueError, RuntimeError) as err:
                # No plan (HiGHS found the window infeasible or ran out of time): heat, and let
                # the backup H stop it at T_max; counted, and the next step plans again.
                st.failed_plans += 1
                st.last_failure = str(err)
                st.plan_u = None
                return 1
            st.plan_u, st.plan_stamp_s, age = np.asarray(result.u, dtype=float), obs.stamp_s, 0
        return int(st.plan_u[age] >= 0.5)

    def _binary_first(self, window: Window, t: float, s: float, relaxed):
        """The LP's u_0 is fractional: re-solve with u_0 = 0 and u_0 = 1 (the rest relaxed, the
        same comfort floors) and keep the cheaper. Rounding instead sets new month peaks: with a
        flat energy price the LP heats a fraction that just fills the month's peak so far (free
        in its peak term), and u_0 >= 0.5 rounded up adds the element's full power on top."""
        best = None
        for u0 in (0, 1):
            try:
                option = plan(self._model, window, t, s, self._band, self._tariff, margin_c=self.margin_c,
                              integer=False, time_limit_s=self.solver_time_limit_s, warm=self._state.warm,
                              fix_first=u0, warm_shift=False)
            except (ValueError, RuntimeError):
                continue   # u_0 = 0 cannot keep the comfort floors: heat
            if best is None or option.bound_eur < best.bound_eur - 1e-9:
                best = option
        return relaxed if best is None else best

    def _peak_guard(self, window: Window, t: float, s: float, chosen):
        """Heating now would set a new month peak (above the peak so far, floored, Eq. 1) at the
        load observed this step: wait, when the tank can (with no heating now, the top layer,
        whose water the tap gets, stays above T_min through the step at the cautious draw
        forecast; the backup H, Eq. 10, still heats the step after if T_b falls below T_min) and
        waiting is cheaper in the window planned from there (comfort floors of what heating from
        the next step on reaches). Without this, a draw forecast too big for the margin (its
        floor is then what full heating from now reaches) forces heating the very quarter an
        appliance runs: public-r12's October, 4.8 kW load + 2.4 kW element."""
        net_on_kw = (window.load_w[0] - window.pv_w[0] + self._model.p_w) / 1000.0
        if net_on_kw <= window.peak_floor_kw[0] + 1e-6:
            return chosen
        m, e0 = self._model, window.e_draw_j[:1]
        t_next, s_next = m.simulate(t, s, [0.0], e0)
        if t_next[1] + (1.0 - m.f_top) * s_next[1] < self._band.t_min_c:   # the top layer: the outlet
            return chosen
        try:
            wait = plan(self._model, window, t, s, self._band, self._tariff, margin_c=self.margin_c,
                        integer=False, time_limit_s=self.solver_time_limit_s, warm=self._state.warm,
                        u_first=0, warm_shift=False)
        except (ValueError, RuntimeError):
            return chosen
        return wait if wait.bound_eur < chosen.bound_eur - 1e-9 else chosen

    # --- state for the agent node's state file ---

    @property
    def failed_plans(self) -> int:
        """Decisions that found no plan and fell back to heating (see act)."""
        return self._state.failed_plans

    def state_arrays(self) -> dict:
        st = self._state
        return {"load_sums": st.load.sums, "load_sq_sums": st.load.sq_sums, "load_counts": st.load.counts,
                "draw_sums": st.draw.sums, "draw_sq_sums": st.draw.sq_sums, "draw_counts": st.draw.counts,
                "pv_last_w": st.pv.last_w, "pv_seen": st.pv.seen,
                "pv_index": np.array(st.pv.index), "month_peak_kw": np.array(st.peak_kw),
                "month": np.array(int(st.month.replace("-", "")) if st.month else 0)}

    def load_state_arrays(self, arrays: dict) -> None:
        st = self._state
        try:
            for target, name in ((st.load, "load"), (st.draw, "draw")):
                for part in ("sums", "sq_sums", "counts"):
                    value = np.asarray(arrays[f"{name}_{part}"], dtype=float)
                    if value.shape != getattr(target, part).shape:
                        raise ValueError(f"{name}_{part} has shape {value.shape}")
                    setattr(target, part, value.copy())
            st.pv.last_w = np.asarray(arrays["pv_last_w"], dtype=float).copy()
            st.pv.seen = np.asarray(arrays["pv_seen"], dtype=bool).copy()
            st.pv.index = float(arrays["pv_index"])
            st.peak_kw = float(arrays["month_peak_kw"])
            month = int(arrays["month"])
            st.month = f"{month // 100:04d}-{month % 100:02d}" if month else ""
        except KeyError as err:
            raise ValueError(f"mpc state lacks {err}") from None


def _local_day(stamp_s: float, tz: ZoneInfo) -> int:
    from datetime import datetime

    return datetime.fromtimestamp(stamp_s, tz).toordinal()


def _month_label(stamp_s: float, tz: ZoneInfo) -> str:
    from datetime import datetime

    local = datetime.fromtimestamp(stamp_s, tz)
    return f"{local.year:04d}-{local.month:02d}"
