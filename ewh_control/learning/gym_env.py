"""Gymnasium view of one house: the same plant, backup, reward and state as the training env.

Observation: the state x_t of Eq. 7 (mdp.STATE_FIELDS, float32). Action: u in {0, 1}, which the
backup controller H (Eq. 10) may override (info["u"] is the applied command). Reward: Eq. 4 in kW.
An episode is the house's data (one year for the built-in houses); it ends truncated, never
terminated, since the tank would go on. Made for libraries such as Stable-Baselines3; the trainer
uses ewh_control.learning.env.EWHVecEnv directly, which steps many houses at once.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from ewh_control.learning.env import EWHVecEnv
from ewh_control.learning.mdp import STATE_FIELDS
from ewh_sim.comfort import ComfortBand
from ewh_sim.datasets import builtin_house
from ewh_sim.household import HouseholdData
from ewh_sim.tank import TankParams


class EWHGymEnv(gym.Env):
    """One EWH in one house, stepped every 15 min."""

    metadata = {"render_modes": []}

    def __init__(self, house: str | HouseholdData = "training", days: int | None = None,
                 tank: TankParams = TankParams(), band: ComfortBand = ComfortBand(),
                 forecast: str = "perfect"):
        data = builtin_house(house, days=days) if isinstance(house, str) else house
        self._env = EWHVecEnv([data], tank=tank, band=band, forecast=forecast)
        # Bounds of Eq. 7's fields (STATE_FIELDS order): temperatures within the plausible range,
        # F_E <= 100/48 (a 25-h day at P_inv), P_PV / F_P unbounded above for non-perfect forecasts.
        big = float(np.finfo(np.float32).max)
        t_lo, t_hi = band.plausible_min_c, band.plausible_max_c
        low = [t_lo] * 4 + [t_lo - band.t_min_c, 0.0, 0.0, -1.0, -1.0, 0.0]
        high = [t_hi] * 4 + [t_hi - band.t_min_c, 2.5, big, 1.0, 1.0, 95.0]
        assert len(low) == len(STATE_FIELDS)
        self.observation_space = gym.spaces.Box(np.array(low, np.float32), np.array(high, np.float32),
                                                dtype=np.float32)
        self.action_space = gym.spaces.Discrete(2)

    def _obs(self) -> np.ndarray:
        return self._env.state()[0].astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """The plant is deterministic: the seed only seeds the spaces (gymnasium's convention)."""
        super().reset(seed=seed)
        self._env.reset()
        return self._obs(), {}

    def step(self, action):
        out = self._env.step(np.array([int(action)]))
        info = {"u": int(out.u[0]), "p_ewh_w": float(out.p_ewh_w[0])}
        return self._obs(), float(out.reward_kw[0]), False, bool(out.episode_end[0]), info
