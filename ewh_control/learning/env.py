"""Vectorised training environment: N houses stepped at once with the ROS nodes' own core calls.

Per step k (semantics of msg_schemas.contract), for every house at once:
  1. observe the state at t_k: tank temperatures at t_k, the step's PV power, the day's forecast
     features F_E (Eq. 8) and F_P (Eq. 9), the local quarter t -> x_t of Eq. 7 (mdp.state);
  2. the policy proposes u; the backup controller H (Eq. 10, controllers.backup_action) decides
     the applied u_phys, exactly as the agent node does;
  3. one fleet of N two-layer tanks (ewh_sim.tank.TwoLayerTank) runs the step with u_phys and the
     step's draw, as the plant node does;
  4. the reward of step k is Eq. 4 (mdp.reward_kw) on the step's mean powers (Eq. 5, 6).
An episode is one data year; when the data end, the series starts again from its first step while
the tank keeps its temperatures (pre-training loops the training year, the paper's 15 years).
The loop is a continuing task: the wrap is a truncation, not a terminal state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ewh_control.control.comfort_floor import ComfortFloor, FloorParams
from ewh_control.control.decision import Observation
from ewh_control.learning.config import PPOConfig
from ewh_control.learning.mdp import (
    P_C_KW,
    QUARTERS_PER_DAY,
    STATE_FIELDS,
    extra_state,
    marginal_bill_eur,
    month_calendar,
    quarter_of_day,
    reward_kw,
    state,
)
from ewh_sim.comfort import ComfortBand, backup_action
from ewh_sim.forecast import house_forecast_features
from ewh_sim.household import HouseholdData
from ewh_sim.tank import TankParams, TwoLayerTank

# Columns of mdp.STATE_FIELDS (Eq. 7) that form the actor and critic inputs.
_MU_T, _DTB, _F_E, _P_S, _T = 0, 4, 5, 6, 9
CRITIC_COLUMNS = slice(0, 9)  # Eq. 17: Eq. 7 without t (mu_t..mu_t3, dT_b, F_E, P_s, t_cos, t_sin)
# What a run records per env and step: T_b at the step's start, then the applied u, P_EWH [W] and
# the outlet temperature [C] of the step (the trainer's test phase and the experiment's baselines).
TRACE_FIELDS = ("t_backup_c", "u", "p_ewh_w", "t_outlet_c")


@dataclass(frozen=True)
class StepOutput:
    """What one step did, per house (arrays of shape (N,))."""

    reward_kw: np.ndarray     # Eq. 4
    u: np.ndarray             # applied command u_phys after the backup (Eq. 10)
    p_ewh_w: np.ndarray       # mean element power of the step
    t_outlet_c: np.ndarray    # water leaving the tank during the step (NaN without a draw)
    cold_draw: np.ndarray     # a draw while the outlet is below T_min (a comfort violation)
    episode_end: np.ndarray   # True where this step was the last of the data year


class EWHVecEnv:
    """N independent houses (any mix of household series of equal length) and one tank fleet."""

    def __init__(self, houses: list[HouseholdData], tank: TankParams = TankParams(),
                 band: ComfortBand = ComfortBand(), forecast: str = "perfect",
                 t_init_c: float = 50.0, p_c_kw: float = P_C_KW, reward: str = "eq4",
                 extra: bool = False, floor: FloorParams = FloorParams(), grid_weight: float = 0.0):
        """reward "eq4" (Eq. 4) or "marginal_bill" (minus mdp.marginal_bill_eur); `extra` appends
        mdp.EXTRA_FIELDS to the state (PPOConfig.critic_extra_state); `floor` the comfort floor's
        parameters (control.comfort_floor; off by default); `grid_weight` prices Eq. 4's grid offtake
        (mdp.reward_kw). All four are issue #24 levers."""
        if not houses:
            raise ValueError("EWHVecEnv needs at least one house")
        lengths = {len(h) for h in houses}
        if len(lengths) != 1:
            raise ValueError(f"all houses must have the same number of steps, got {sorted(lengths)}")
        if any(h.step_s != tank.step_s for h in houses):
            raise ValueError(f"house step_s must equal the tank's step_s ({tank.step_s} s)")
        self.n = len(houses)
        self.n_steps = lengths.pop()
        self.tank_params, self.band, self.t_init_c, self.p_c_kw = tank, band, t_init_c, p_c_kw
        self.reward_kind, self.extra, self.floor_params = reward, extra, floor
        self.grid_weight = grid_weight
        self.tracks_peak = reward == "marginal_bill" or extra  # the month's peak enters the MDP
        # The trainer repeats one house object per agent and env: per-step series that need
        # Python datetime work (forecast features Eq. 8-9, the quarter t of Eq. 7) are computed
        # once per distinct house and per distinct calendar, then indexed out to the rows.
        distinct = list({id(h): h for h in houses}.values())
        position = {id(h): r for r, h in enumerate(distinct)}
        rows = np.array([position[id(h)] for h in houses], dtype=np.int64)
        calendars: dict[tuple[float, float], np.ndarray] = {}
        quarters = []
        for h in distinct:
            key = (h.start_s, h.step_s)
            if key not in calendars:
                calendars[key] = quarter_of_day(h.start_s + h.step_s * np.arange(self.n_steps))
            quarters.append(calendars[key])
        features = [house_forecast_features(h, forecast) for h in distinct]
        self.stamp_s = np.stack([h.start_s + h.step_s * np.arange(self.n_steps) for h in distinct])[rows]
        self.pv_w = np.stack([h.pv_w for h in distinct])[rows]
        self.load_w = np.stack([h.load_w for h in distinct])[rows]
        # The plant node clips draws the physics cannot take (Plant.admissible_draw_l).
        self.draw_l = np.minimum(np.stack([h.draw_l for h in distinct]), tank.max_draw_l_per_step)[rows]
        self.f_e = np.stack([f[0] for f in features])[rows]
        self.f_p_w = np.stack([f[1] for f in features])[rows]
        self.quarter = np.stack(quarters)[rows]
        if self.tracks_peak or floor.peak_hours > 0:  # the local month of every step
            months = {(h.start_s, h.step_s): month_calendar(self.stamp_s[np.flatnonzero(rows == r)[0]])
                      for r, h in enumerate(distinct)}
            self.month = np.stack([months[(h.start_s, h.step_s)][0] for h in distinct])[rows]
            self.month_left = np.stack([months[(h.start_s, h.step_s)][1] for h in distinct])[rows]
        # Draws of the last hour and of the coming hour a day ago (the data looped): the extra
        # state and the comfort floor's persistence forecast (issue #24 levers).
        d = np.stack([np.minimum(h.draw_l, tank.max_draw_l_per_step) for h in distinct])
        hour = sum(np.roll(d, j, axis=1) for j in range(1, 5))  # steps k-4 .. k-1
        self.draw_last_hour_l = hour[rows]
        self.draw_next_hour_yesterday_l = np.roll(hour, QUARTERS_PER_DAY - 4, axis=1)[rows]
        self.reset()

    def reset(self) -> np.ndarray:
        """Every tank at t_init_c, every house at the first step of its data; the state Eq. 7."""
        self.tank = TwoLayerTank(self.tank_params, n=self.n, t_init_c=self.t_init_c)
        self.k = 0  # steps run since reset; the data index is k mod n_steps
        self.mu_history_c = np.repeat(self.tank.t_mean_c[:, None], 4, axis=1)
        self.month_peak_w = np.zeros(self.n)  # the month's highest offtake so far
        self.peak_month = np.full(self.n, -1, dtype=np.int64)
        self.floor = ComfortFloor(self.n, self.floor_params, self.tank_params, self.band)
        self._observe_floor(np.zeros(self.n))
        return self.state()

    def _observe_floor(self, u_prev: np.ndarray) -> None:
        """The comfort floor's readings at the start of step k, as the agent node has them."""
        i = self.data_index
        if self.floor_params.peak_hours > 0:
            self.floor.observe(self.k, self.tank.t_mean_c, u_prev, self.load_w[:, i] - self.pv_w[:, i],
                               self.month[:, i], t_backup_c=self.tank.t_backup_c)
        else:
            self.floor.observe(self.k, self.tank.t_mean_c, u_prev, t_backup_c=self.tank.t_backup_c)

    @property
    def data_index(self) -> int:
        return self.k % self.n_steps

    def state(self) -> np.ndarray:
        """x_t of Eq. 7, shape (N, 10), observed at the current step's start; with `extra`,
        mdp.EXTRA_FIELDS follow, shape (N, 15)."""
        i = self.data_index
        x = state(self.mu_history_c, self.tank.t_backup_c, self.band.t_min_c, self.f_e[:, i],
                  self.pv_w[:, i], self.f_p_w[:, i], self.quarter[:, i])
        if not self.extra:
            return x
        peak = np.where(self.peak_month == self.month[:, i], self.month_peak_w, 0.0)
        return np.concatenate([x, extra_state(self.load_w[:, i], self.pv_w[:, i], peak,
                                              self.month_left[:, i], self.draw_last_hour_l[:, i],
                                              self.draw_next_hour_yesterday_l[:, i])], axis=1)

    def step(self, u_policy) -> StepOutput:
        """Run the current step with the policy's proposals; the backup H has the last word."""
        i = self.data_index
        u = backup_action(self.tank.t_backup_c, u_policy, self.band)
        draw = self.draw_l[:, i]
        result = self.tank.step(u, draw)
        if self.tracks_peak:
            new_month = self.peak_month != self.month[:, i]
            self.month_peak_w[new_month], self.peak_month[new_month] = 0.0, self.month[new_month, i]
            peak_before = self.month_peak_w.copy()
            net_w = result.p_el_w + self.load_w[:, i] - self.pv_w[:, i]  # Eq. 5
            self.month_peak_w = np.maximum(self.month_peak_w, net_w)
        if self.reward_kind == "marginal_bill":
            r = -marginal_bill_eur(result.p_el_w, self.load_w[:, i], self.pv_w[:, i], peak_before,
                                   self.tank_params.step_s)
        else:
            r = reward_kw(result.p_el_w, self.load_w[:, i], self.pv_w[:, i], self.p_c_kw, self.grid_weight)
        cold = (draw > 0) & (result.t_outlet_c < self.band.t_min_c)
        self.k += 1
        self.mu_history_c = np.concatenate([self.tank.t_mean_c[:, None], self.mu_history_c[:, :3]],
                                           axis=1)
        self._observe_floor(u)
        end = np.full(self.n, i == self.n_steps - 1)
        return StepOutput(reward_kw=r, u=u, p_ewh_w=result.p_el_w, t_outlet_c=result.t_outlet_c,
                          cold_draw=cold, episode_end=end)

    def get_state(self) -> dict[str, np.ndarray]:
        """Everything that evolves, for a checkpoint (the data and parameters are rebuilt)."""
        out = {"t_top_c": self.tank.t_top_c.copy(), "t_bottom_c": self.tank.t_bottom_c.copy(),
               "mu_history_c": self.mu_history_c.copy(), "k": np.array([self.k], dtype=np.int64)}
        if self.floor_params.raise_c > 0:
            out.update({f"floor.{k}": v for k, v in self.floor.get_state().items()})
        if self.tracks_peak:
            out.update(month_peak_w=self.month_peak_w.copy(), peak_month=self.peak_month.copy())
        return out

    def set_state(self, saved: dict[str, np.ndarray]) -> None:
        for name, shape in (("t_top_c", (self.n,)), ("t_bottom_c", (self.n,)),
                            ("mu_history_c", (self.n, 4))):
            if tuple(saved[name].shape) != shape:
                raise ValueError(f"env state {name} has shape {tuple(saved[name].shape)}, "
                                 f"this env needs {shape}")
        self.tank.t_top_c = np.array(saved["t_top_c"], dtype=float)
        self.tank.t_bottom_c = np.array(saved["t_bottom_c"], dtype=float)
        self.mu_history_c = np.array(saved["mu_history_c"], dtype=float)
        self.k = int(saved["k"][0])
        if self.floor_params.raise_c > 0:
            self.floor.set_state({k[len("floor."):]: v for k, v in saved.items() if k.startswith("floor.")})
        if self.tracks_peak:
            self.month_peak_w = np.array(saved["month_peak_w"], dtype=float).reshape(self.n)
            self.peak_month = np.array(saved["peak_month"], dtype=np.int64).reshape(self.n)


def config_env(houses: list[HouseholdData], cfg: PPOConfig, band: ComfortBand) -> EWHVecEnv:
    """The env a PPOConfig learns in: its reward, the extra state its actor or critic reads, its
    comfort floor (the trainer's phases and the teacher's samples)."""
    return EWHVecEnv(houses, band=band, reward=cfg.reward,
                     extra=cfg.critic_extra_state or cfg.actor_net_load, floor=cfg.floor,
                     grid_weight=cfg.reward_grid_weight)


def comfort_floor(env: EWHVecEnv) -> np.ndarray:
    """The comfort floor's request per env (int8, control.comfort_floor): 1 where T_b is below
    T_min + raise_c before a draw the house took a day ago (estimated from the tank's heat balance,
    as the agent node estimates it) and the net load is within the guard; the trainer ORs it into
    the policy's u before the backup H (Eq. 10), which keeps the last word. HC and RBC never see it."""
    i = env.data_index
    return env.floor.u(env.tank.t_backup_c, env.band.t_min_c, env.load_w[:, i] - env.pv_w[:, i])


def actor_input(x: np.ndarray, band: ComfortBand, net_load: bool = False) -> np.ndarray:
    """Eq. 16 from Eq. 7 rows: (T_b [C], mu_t [C], F_E, P_PV/F_P, t), shape (N, 5); with
    `net_load` (PPOConfig.actor_net_load; rows with mdp.EXTRA_FIELDS) (P_D - P_PV) / 5 kW follows."""
    cols = [x[:, _DTB] + band.t_min_c, x[:, _MU_T], x[:, _F_E], x[:, _P_S], x[:, _T]]
    return np.stack(cols + ([x[:, len(STATE_FIELDS)]] if net_load else []), axis=1)


def critic_input(x: np.ndarray, extra: bool = False) -> np.ndarray:
    """Eq. 17 from Eq. 7 rows: every feature but t, shape (N, 9); with `extra`
    (PPOConfig.critic_extra_state) the rows' mdp.EXTRA_FIELDS after t follow: shape (N, 14)."""
    if not extra:
        return x[:, CRITIC_COLUMNS]
    return np.concatenate([x[:, CRITIC_COLUMNS], x[:, len(STATE_FIELDS):]], axis=1)


def new_trace(n_envs: int, n_steps: int) -> dict[str, np.ndarray]:
    return {name: np.zeros((n_envs, n_steps)) for name in TRACE_FIELDS}


def record_step(trace: dict[str, np.ndarray], k: int, t_backup_c: np.ndarray, out: StepOutput) -> None:
    """Column k of a trace: T_b at the step's start and what the step did."""
    trace["t_backup_c"][:, k] = t_backup_c
    trace["u"][:, k], trace["p_ewh_w"][:, k], trace["t_outlet_c"][:, k] = out.u, out.p_ewh_w, out.t_outlet_c


def run_controllers(env: EWHVecEnv, controllers: list, n_steps: int) -> dict[str, np.ndarray]:
    """n_steps from reset with one rule-based controller per env row (HC, RBC): each proposes on
    the Observation the agent node would build, the env's backup H (Eq. 10) has the last word."""
    if len(controllers) != env.n:
        raise ValueError(f"run_controllers needs one controller per env ({env.n}), got {len(controllers)}")
    env.reset()
    trace = new_trace(env.n, n_steps)
    u_prev = np.zeros(env.n, dtype=np.int8)
    for k in range(n_steps):
        i, t_b, t_mean = env.data_index, env.tank.t_backup_c, env.tank.t_mean_c
        proposals = np.array([
            c.act(Observation(env.stamp_s[r, i], t_b[r], t_mean[r], env.pv_w[r, i], env.load_w[r, i],
                              int(u_prev[r]), env.f_e[r, i], env.f_p_w[r, i]))
            for r, c in enumerate(controllers)], dtype=np.int8)
        out = env.step(proposals)
        record_step(trace, k, t_b, out)
        u_prev = out.u.astype(np.int8)
    return trace
