"""Controllers that decide the element command each 15-min step, and the backup that guards them.

Every controller proposes u in {0, 1}; `decide` then applies the backup controller H (Eq. 10) on
the backup sensor, so no policy can push the tank outside [T_min, T_max]. A NaN, infinite or
implausible reading never reaches a policy: `decide` takes the safe action instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import ClassVar
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import numpy as np


@dataclass(frozen=True)
class ComfortBand:
    """Temperature limits of the backup controller, Eq. 10 (paper: 45 C and 55 C).

    Readings outside [plausible_min_c, plausible_max_c] are treated as sensor faults.
    """

    t_min_c: float = 45.0
    t_max_c: float = 55.0
    plausible_min_c: float = 0.0
    plausible_max_c: float = 100.0

    def __post_init__(self) -> None:
        for name in ("t_min_c", "t_max_c", "plausible_min_c", "plausible_max_c"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"comfort parameter {name} must be finite, got {getattr(self, name)!r}")
        if self.t_min_c >= self.t_max_c:
            raise ValueError(
                f"comfort parameter t_min_c ({self.t_min_c}) must be below t_max_c ({self.t_max_c})")
        if not self.plausible_min_c < self.t_min_c or not self.t_max_c < self.plausible_max_c:
            raise ValueError(
                "comfort parameters must satisfy plausible_min_c < t_min_c < t_max_c < plausible_max_c,"
                f" got {self.plausible_min_c}, {self.t_min_c}, {self.t_max_c}, {self.plausible_max_c}")


def backup_action(t_backup_c, u, band: ComfortBand):
    """Eq. 10: u_phys = H(T_b, u): 1 at or below T_min, 0 at or above T_max, else u."""
    t = np.asarray(t_backup_c, dtype=float)
    u = np.asarray(u)
    return np.where(t <= band.t_min_c, 1, np.where(t >= band.t_max_c, 0, u)).astype(np.int8)


@dataclass(frozen=True)
class Observation:
    """What a controller sees at the start of a step (see msg_schemas.contract for semantics)."""

    stamp_s: float
    t_backup_c: float
    t_mean_c: float
    pv_w: float
    load_w: float
    u_prev: int  # command applied in the previous step
    f_e: float = math.nan    # the day's PV energy forecast feature, Eq. 8
    f_p_w: float = math.nan  # the day's PV peak forecast, Eq. 9

    @classmethod
    def from_records(cls, state: dict, inputs: dict, u_prev: int) -> "Observation":
        """The view of one step from its /ewh/state and /household/inputs records."""
        return cls(stamp_s=state["stamp_s"], t_backup_c=state["t_backup_c"],
                   t_mean_c=state["t_mean_c"], pv_w=inputs["pv_w"], load_w=inputs["load_w"],
                   u_prev=u_prev, f_e=inputs.get("f_e", math.nan),
                   f_p_w=inputs.get("f_p_w", math.nan))


@dataclass(frozen=True)
class HysteresisController:
    """HC, the paper's baseline: keep the previous command and let Eq. 10 switch at the limits.

    With H on top this heats from T_min up to T_max and then rests until T_b falls to T_min again.
    """

    name: ClassVar[str] = "hc"

    def act(self, obs: Observation) -> int:
        return int(obs.u_prev)


@dataclass(frozen=True)
class RuleBasedController:
    """RBC (paper Sec. 3.1): ask for heat during `duration_h` hours from `t_rbc_h` local time.

    Outside the window it is the hysteresis controller; the backup H still stops it at T_max.
    The paper runs t_rbc_h in {10, 11, 12, 13} and reports the best per house.
    """

    name: ClassVar[str] = "rbc"
    t_rbc_h: float = 11.0
    duration_h: float = 4.0
    timezone: str = "Europe/Brussels"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.t_rbc_h) and 0.0 <= self.t_rbc_h < 24.0):
            raise ValueError(f"parameter t_rbc_h must be within [0, 24) h, got {self.t_rbc_h!r}")
        if not (math.isfinite(self.duration_h) and 0.0 < self.duration_h <= 24.0):
            raise ValueError(f"parameter duration_h must be within (0, 24] h, got {self.duration_h!r}")
        try:
            object.__setattr__(self, "_tz", ZoneInfo(self.timezone))
        except (ZoneInfoNotFoundError, ValueError):
            raise ValueError(f"parameter timezone: unknown time zone {self.timezone!r}") from None

    def act(self, obs: Observation) -> int:
        local = datetime.fromtimestamp(obs.stamp_s, self._tz)
        hours_in = (local.hour + local.minute / 60.0 - self.t_rbc_h) % 24.0
        return 1 if hours_in < self.duration_h else int(obs.u_prev)


SHIPPED_POLICY = str(Path(__file__).resolve().parent / "policies" / "expert_ppo.safetensors")


@dataclass(frozen=True)
class PPOController:
    """A PPO actor from a checkpoint of `python -m ewh_control.train` (expert or fully connected).

    Greedy on the actor input of Eq. 16: (T_b, mu, F_E, P_PV / F_P, t), t the local quarter of the
    day. The default is the shipped expert actor, pre-trained 15 years on the training set.

    With `learn_online` it keeps learning instead, as the trainer's test phase (ewh_control.online):
    the stochastic policy acts, every step's P_EWH comes in through `observe_power` (the node's
    /ewh/power or heater record), and PPO updates every `rollout_steps` of the checkpoint's config.
    `sampling_seed` seeds its generator (trainer: seed * 1009 + 1 + test-house index; the default
    is that of seed 0 on the first test house); `rated_power_w` estimates a step's P_EWH from the
    applied command when no power reading came.
    """

    name: ClassVar[str] = "ppo"
    checkpoint: str = SHIPPED_POLICY
    agent: int = 0
    timezone: str = "Europe/Brussels"
    learn_online: bool = False
    sampling_seed: int = 1
    rated_power_w: float = 2400.0  # ewh_sim.tank.TankParams' default element

    def __post_init__(self) -> None:
        from ewh_control.train import CheckpointError, load_policy  # torch only when asked for

        if not isinstance(self.learn_online, bool):
            raise ValueError(f"parameter learn_online must be a bool, got "
                             f"{type(self.learn_online).__name__} {self.learn_online!r}")
        for name in ("agent", "sampling_seed"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool):
                raise ValueError(f"parameter {name} must be an int, got {type(value).__name__} {value!r}")
        if not (math.isfinite(self.rated_power_w) and self.rated_power_w > 0):
            raise ValueError(f"parameter rated_power_w must be > 0 W, got {self.rated_power_w!r}")
        try:
            if self.learn_online:
                from ewh_control.online import OnlineLearner

                object.__setattr__(self, "_learner", OnlineLearner.from_checkpoint(
                    self.checkpoint, agent=self.agent, sampling_seed=self.sampling_seed,
                    timezone=self.timezone, rated_power_w=self.rated_power_w))
            else:
                object.__setattr__(self, "_policy", load_policy(self.checkpoint, agent=self.agent))
        except (CheckpointError, OSError) as err:
            raise ValueError(f"parameter checkpoint: {err}") from None

    def act(self, obs: Observation) -> int:
        if self.learn_online:
            return self._learner.act(obs)
        from ewh_control.mdp import quarter_of_day

        pv_share = obs.pv_w / obs.f_p_w if obs.f_p_w > 0 else 0.0
        x = np.array([obs.t_backup_c, obs.t_mean_c, obs.f_e, pv_share,
                      quarter_of_day(obs.stamp_s, self.timezone)[0]])
        p_on = self._policy.p_on(x)
        if not math.isfinite(p_on):
            raise ValueError(f"the policy gave P(u=1) = {p_on} for input {x.tolist()}")
        return int(p_on >= 0.5)

    # --- online learning (no-ops for the greedy actor) ---

    @property
    def awaiting_power_s(self) -> float | None:
        """Stamp of the step whose element power the learner still needs, else None."""
        return self._learner.awaiting_power_s if self.learn_online else None

    def observe_power(self, stamp_s: float, p_ewh_w: float) -> None:
        """The mean element power [W] of step `stamp_s`, for the reward Eq. 4."""
        if self.learn_online:
            self._learner.observe_power(stamp_s, p_ewh_w)

    def state_arrays(self) -> dict:
        return self._learner.state_arrays() if self.learn_online else {}

    def load_state_arrays(self, arrays: dict) -> None:
        if not self.learn_online:
            raise ValueError("it holds online-learning state but learn_online is false")
        self._learner.load_state_arrays(arrays)


CONTROLLERS = {c.name: c for c in (HysteresisController, RuleBasedController, PPOController)}


def controller_class(name: str):
    """The controller class behind a ROS-parameter name."""
    try:
        return CONTROLLERS[name]
    except KeyError:
        raise ValueError(
            f"parameter controller: unknown controller {name!r}, choose one of {sorted(CONTROLLERS)}"
        ) from None


def make_controller(name: str, **params):
    """Build a controller by name; `params` are its dataclass fields (e.g. t_rbc_h for rbc)."""
    return controller_class(name)(**params)


@dataclass(frozen=True)
class Decision:
    u: int          # applied command, after the backup controller
    u_policy: int   # what the controller asked for
    fallback: bool  # a bad reading forced the safe action
    reason: str = ""


def _plausible(t_c: float, band: ComfortBand) -> bool:
    return math.isfinite(t_c) and band.plausible_min_c <= t_c <= band.plausible_max_c


def decide(controller, obs: Observation, band: ComfortBand) -> Decision:
    """One control decision: the policy, then the backup; or the safe action on a bad reading.

    Safe action: the backup H on the best valid temperature with the element asked off, so it heats
    only below T_min and never above T_max; off when no temperature can be trusted (the heater's
    own cut-out thermostat still protects the tank). A policy that fails (a NaN from a network)
    gets the same: the backup H with the element asked off.
    """
    if _plausible(obs.t_backup_c, band) and _plausible(obs.t_mean_c, band):
        try:
            u_policy = int(controller.act(obs))
        except ValueError as err:
            return Decision(int(backup_action(obs.t_backup_c, 0, band)), 0, True, f"policy failed: {err}")
        return Decision(int(backup_action(obs.t_backup_c, u_policy, band)), u_policy, False)
    for name in ("t_backup_c", "t_mean_c"):
        t = getattr(obs, name)
        if _plausible(t, band):
            reason = f"implausible reading ({obs.t_backup_c=}, {obs.t_mean_c=}): backup on {name}"
            return Decision(int(backup_action(t, 0, band)), 0, True, reason)
    reason = f"no valid temperature ({obs.t_backup_c=}, {obs.t_mean_c=}): element off"
    return Decision(0, 0, True, reason)
