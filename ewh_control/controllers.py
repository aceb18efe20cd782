"""Controllers that decide the element command each 15-min step, and the backup that guards them.

Every controller proposes u in {0, 1}; `decide` then applies the backup controller H (Eq. 7) on
the backup sensor, so no policy can push the tank outside [T_min, T_max]. A NaN, infinite or
implausible reading never reaches a policy: `decide` takes the safe action instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ComfortBand:
    """Temperature limits of the backup controller, Eq. 7 (paper: 45 C and 55 C).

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
    """Eq. 7: u_phys = H(T_b, u): 1 at or below T_min, 0 at or above T_max, else u."""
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

    @classmethod
    def from_records(cls, state: dict, inputs: dict, u_prev: int) -> "Observation":
        """The view of one step from its /ewh/state and /household/inputs records."""
        return cls(stamp_s=state["stamp_s"], t_backup_c=state["t_backup_c"],
                   t_mean_c=state["t_mean_c"], pv_w=inputs["pv_w"], load_w=inputs["load_w"],
                   u_prev=u_prev)


class HysteresisController:
    """HC, the paper's baseline: keep the previous command and let Eq. 7 switch at the limits.

    With H on top this heats from T_min up to T_max and then rests until T_b falls to T_min again.
    """

    name = "hc"

    def act(self, obs: Observation) -> int:
        return int(obs.u_prev)


CONTROLLERS = {HysteresisController.name: HysteresisController}


def make_controller(name: str):
    """Build a controller by its ROS-parameter name."""
    try:
        return CONTROLLERS[name]()
    except KeyError:
        raise ValueError(
            f"parameter controller: unknown controller {name!r}, choose one of {sorted(CONTROLLERS)}"
        ) from None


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
    own cut-out thermostat still protects the tank).
    """
    if _plausible(obs.t_backup_c, band) and _plausible(obs.t_mean_c, band):
        u_policy = int(controller.act(obs))
        return Decision(int(backup_action(obs.t_backup_c, u_policy, band)), u_policy, False)
    for name in ("t_backup_c", "t_mean_c"):
        t = getattr(obs, name)
        if _plausible(t, band):
            reason = f"implausible reading ({obs.t_backup_c=}, {obs.t_mean_c=}): backup on {name}"
            return Decision(int(backup_action(t, 0, band)), 0, True, reason)
    reason = f"no valid temperature ({obs.t_backup_c=}, {obs.t_mean_c=}): element off"
    return Decision(0, 0, True, reason)
