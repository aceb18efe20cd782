"""A trained PPO actor as a controller: greedy from a checkpoint, or learning online."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import numpy as np

from ewh_control.control.comfort_floor import ComfortFloor
from ewh_control.control.decision import Observation
from ewh_control.learning.mdp import local_quarter, month_calendar
from ewh_sim.comfort import ComfortBand
from ewh_sim.tank import TankParams

POLICIES = Path(__file__).resolve().parent / "policies"
# The agent's default: the project's learner (learning.config.SHIPPED_LEVERS), greedy.
SHIPPED_POLICY = str(POLICIES / "shipped.safetensors")
# The paper's expert PPO (Eq. 4, 7, 16 as written): what online learning starts from by default,
# since it learns from the paper's MDP only.
PAPER_POLICY = str(POLICIES / "expert_ppo.safetensors")


@dataclass(frozen=True)
class PPOController:
    """A PPO actor from a checkpoint of `python -m ewh_control.learning.train` (expert or fully connected).

    Greedy on the actor input of Eq. 16: (T_b, mu, F_E, P_PV / F_P, t), t the local quarter of the
    day, through the actor's numpy forward (ewh_control.learning.numpy_policy: no torch in the
    process). The default is the shipped expert actor, pre-trained 15 years on the training set.

    A checkpoint trained with the comfort floor (PPOConfig.comfort_floor_raise_c) runs it too, as
    the trainer does: the floor estimates each step's tap draw from the mean temperature's heat
    balance (a tank of `volume_l` with an element of `rated_power_w`) and heats ahead of the draws of
    the coming hour, their mean over the last comfort_floor_draw_days days (and, with
    comfort_floor_peak_hours, of yesterday's peaks, and with comfort_floor_preempt_c of the backup
    near T_min: the month's peak from the readings' net load and u_prev x `rated_power_w`); a step
    missing from the stamps counts as one without a draw.

    With `learn_online` it keeps learning instead, as the trainer's test phase
    (ewh_control.learning.online, with torch): the stochastic policy acts, every step's P_EWH comes
    in through `observe_power` (the node's /ewh/power or heater record), and PPO updates every
    `rollout_steps` of the checkpoint's config.
    `sampling_seed` seeds its generator (trainer: seed * 1009 + 1 + test-house index; the default
    is that of seed 0 on the first test house); `rated_power_w` estimates a step's P_EWH from the
    applied command when no power reading came.
    """

    name: ClassVar[str] = "ppo"
    checkpoint: str = ""
    agent: int = 0
    timezone: str = "Europe/Brussels"
    learn_online: bool = False
    sampling_seed: int = 1
    rated_power_w: float = 2400.0  # ewh_sim.tank.TankParams' default element
    volume_l: float = 200.0        # the tank, for the comfort floor's draw estimate

    def __post_init__(self) -> None:
        from ewh_control.learning.checkpoint import CheckpointError
        from ewh_control.learning.numpy_policy import load_numpy_policy

        if not isinstance(self.learn_online, bool):
            raise ValueError(f"parameter learn_online must be a bool, got "
                             f"{type(self.learn_online).__name__} {self.learn_online!r}")
        for name in ("agent", "sampling_seed"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool):
                raise ValueError(f"parameter {name} must be an int, got {type(value).__name__} {value!r}")
        for name in ("rated_power_w", "volume_l"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"parameter {name} must be > 0, got {value!r}")
        if not self.checkpoint:
            object.__setattr__(self, "checkpoint", PAPER_POLICY if self.learn_online else SHIPPED_POLICY)
        try:
            if self.learn_online:
                from ewh_control.learning.online import OnlineLearner

                object.__setattr__(self, "_learner", OnlineLearner.from_checkpoint(
                    self.checkpoint, agent=self.agent, sampling_seed=self.sampling_seed,
                    timezone=self.timezone, rated_power_w=self.rated_power_w))
            else:
                policy = load_numpy_policy(self.checkpoint, agent=self.agent)
                object.__setattr__(self, "_policy", policy)
                object.__setattr__(self, "_floor", ComfortFloor(
                    1, policy.floor, TankParams(rated_power_w=self.rated_power_w, volume_l=self.volume_l),
                    ComfortBand(t_min_c=policy.t_min_c, t_max_c=policy.t_max_c)))
        except (CheckpointError, OSError) as err:
            raise ValueError(f"parameter checkpoint: {err}") from None
        try:
            object.__setattr__(self, "_tz", ZoneInfo(self.timezone))
        except (ZoneInfoNotFoundError, ValueError, TypeError):
            raise ValueError(f"parameter timezone: unknown time zone {self.timezone!r}") from None

    def act(self, obs: Observation) -> int:
        if self.learn_online:
            return self._learner.act(obs)
        pv_share = obs.pv_w / obs.f_p_w if obs.f_p_w > 0 else 0.0
        x = [obs.t_backup_c, obs.t_mean_c, obs.f_e, pv_share, local_quarter(obs.stamp_s, self._tz)]
        if self._policy.n_inputs == 6:  # PPOConfig.actor_net_load: (P_D - P_PV) / 5 kW, as env.actor_input
            x.append((obs.load_w - obs.pv_w) / 5000.0)
        x = np.array(x, dtype=np.float32)
        p_on = self._policy.p_on(x)
        if not math.isfinite(p_on):
            raise ValueError(f"the policy gave P(u=1) = {p_on} for input {x.tolist()}")
        return max(int(p_on >= 0.5), self._floor_u(obs))

    def _floor_u(self, obs: Observation) -> int:
        """The comfort floor's request for this step (0 when the checkpoint has none)."""
        floor = self._floor
        if floor.params.raise_c <= 0:
            return 0
        step = round(obs.stamp_s / floor.tank.step_s)
        if floor.params.peak_hours > 0:  # the month's peak: the agent's own net load and commands
            floor.observe(step, np.array([obs.t_mean_c]), np.array([obs.u_prev]),
                          np.array([obs.load_w - obs.pv_w]), month_calendar(obs.stamp_s, self.timezone)[0],
                          t_backup_c=np.array([obs.t_backup_c]))
        else:
            floor.observe(step, np.array([obs.t_mean_c]), np.array([obs.u_prev]),
                          t_backup_c=np.array([obs.t_backup_c]))
        return int(floor.u(np.array([obs.t_backup_c]), self._policy.t_min_c,
                           np.array([obs.load_w - obs.pv_w]))[0])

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
