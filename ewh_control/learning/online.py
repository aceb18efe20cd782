"""Online PPO learning for one house, as in the trainer's test phase (paper Sec. 3.1). No rclpy.

The paper's agent keeps learning on the test house for a year, starting from pre-trained weights.
`OnlineLearner` does that behind the agent node and `simulation.run_in_process`, one step at a
time, with exactly the trainer's calls (`ewh_control.train._test_phase` and `collect`):

  act(obs)            step k starts: its state x_k (Eq. 7, mu history kept here) -> u_k sampled
                      by the stochastic policy through a RolloutBuilder; every `rollout_steps`
                      steps, before acting, the finished rollout goes to `PPO.update` (Eq. 11-15)
                      with V(x_k) as bootstrap;
  observe_power(...)  step k has run: its mean element power P_EWH gives the reward Eq. 4
                      (`mdp.reward_kw`, with the config's reward_grid_weight) with the load
                      and PV of step k.

A PPO with one agent seeded with `sampling_seed` (the trainer uses seed * 1009 + 1 + house index),
the pre-trained weights of one agent of a trainer file and a fresh Adam, as the test phase does:
on the same house and seed it reproduces the trainer bit for bit.

Persistence: `state_arrays()` holds everything a restart needs (weights, Adam, generator, the
partial rollout, the mu history, counters, the step awaiting its power), as named numpy arrays for
the agent node's atomic `state_file` (ewh_control.agent.state_file); `load_state_arrays` refuses, with
a ValueError saying why, a state of another format, architecture, configuration or comfort band.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import torch

from ewh_control.control.decision import Observation
from ewh_control.learning.checkpoint import CheckpointError, checkpoint_agents
from ewh_control.learning.mdp import P_C_KW, quarter_of_day, reward_kw, state
from ewh_control.learning.ppo import PPO, PPOConfig
from ewh_control.learning.rollout import RolloutBuilder
from ewh_sim.comfort import ComfortBand
from msg_schemas.wallclock import HeldSignal

FORMAT = "ewh_control.online/2"  # /2: the expert actor of ewh_control.train/2


class OnlineLearner:
    """PPO (A = 1) learning online on one house; see the module docstring for the step protocol."""

    def __init__(self, cfg: PPOConfig, band: ComfortBand, weights: dict[str, torch.Tensor],
                 sampling_seed: int, timezone: str = "Europe/Brussels",
                 rated_power_w: float = 2400.0, p_c_kw: float = P_C_KW):
        # One thread: bit-identical results in every process, and one core per node on 2 cores.
        torch.set_num_threads(1)
        levers = [name for name, on in (("reward", cfg.reward != "eq4"),
                                        ("critic_extra_state", cfg.critic_extra_state),
                                        ("actor_net_load", cfg.actor_net_load),
                                        ("comfort_lagrangian", cfg.comfort_lagrangian),
                                        ("comfort_floor_raise_c", cfg.comfort_floor_raise_c > 0)) if on]
        if levers:  # they need the month's peak, the draws or the outlet temperature at the agent
            raise ValueError(f"online learning supports the paper's MDP only; this config sets {levers} "
                             "(issue #24 levers: the agent node can run such a checkpoint greedily)")
        self.cfg, self.band, self.sampling_seed = cfg, band, int(sampling_seed)
        self.timezone, self.rated_power_w, self.p_c_kw = timezone, rated_power_w, p_c_kw
        self.ppo = PPO(cfg, band, [self.sampling_seed])
        self.ppo.load_state_tensors(weights, weights_only=True)  # fresh Adam, as the test phase
        self.builder = RolloutBuilder(self.ppo, cfg.rollout_steps, 1)
        self.mu_history_c: np.ndarray | None = None  # mu_t .. mu_t-3 of Eq. 7 [C]
        self.pending: tuple[float, float, float] | None = None  # (stamp_s, load_w, pv_w) unrewarded
        self.steps = self.updates = self.estimated_rewards = 0
        self._check_weights()

    @classmethod
    def from_checkpoint(cls, path: str | Path, agent: int = 0, sampling_seed: int = 1,
                        **kwargs) -> "OnlineLearner":
        """Agent `agent` of a pretrained/final/checkpoint file of ewh_control.learning.train; CheckpointError
        naming the file if it is unusable."""
        cfg, band, weights, _ = checkpoint_agents(path, agent)
        weights = {k: torch.from_numpy(v[agent:agent + 1]) for k, v in weights.items()}
        try:
            return cls(cfg, band, weights, sampling_seed, **kwargs)
        except ValueError as err:
            raise CheckpointError(f"{path}: {err}") from None
        except RuntimeError as err:
            raise CheckpointError(f"{path}: weights do not fit the architecture in its header ({err})") from None

    # --- the step protocol ----------------------------------------------------------------------

    @property
    def awaiting_power_s(self) -> float | None:
        """Stamp of the step acted on whose P_EWH (hence reward) is still missing, else None."""
        return None if self.pending is None else self.pending[0]

    def observe_power(self, stamp_s: float, p_ewh_w: float) -> bool:
        """The mean element power [W] of step `stamp_s`; True if it was the step awaiting it.

        Any other stamp (an old or repeated record) and a non-finite power are ignored.
        """
        if self.pending is None or stamp_s != self.pending[0] or not math.isfinite(p_ewh_w):
            return False
        self._reward(p_ewh_w)
        return True

    def act(self, obs: Observation) -> int:
        """u_k of the stochastic policy for the step starting at obs.stamp_s (before the backup).

        A ValueError (the agent then takes the safe action) when Eq. 4 or Eq. 7 cannot be formed:
        non-finite features or unknown load. A previous step whose power never came is rewarded
        with obs.u_prev x rated_power_w (counted in `estimated_rewards`).
        """
        if self.pending is not None:
            self.estimated_rewards += 1
            self._reward(float(obs.u_prev) * self.rated_power_w)
        mu = (np.full(4, obs.t_mean_c) if self.mu_history_c is None
              else np.concatenate([[obs.t_mean_c], self.mu_history_c[:3]]))
        x = state(mu[None, :], obs.t_backup_c, self.band.t_min_c, obs.f_e, obs.pv_w, obs.f_p_w,
                  quarter_of_day(obs.stamp_s, self.timezone))
        if not (np.isfinite(x).all() and math.isfinite(obs.load_w)):
            raise ValueError(f"cannot learn on stamp {obs.stamp_s:.0f}: state {x[0].tolist()}, "
                             f"load {obs.load_w} W (household inputs missing?)")
        self.mu_history_c = mu
        if self.builder.full:  # the trainer: collect n steps, update with V(x after them), repeat
            self.ppo.update(*self.builder.finish(x))
            self.updates += 1
            self.builder = RolloutBuilder(self.ppo, self.cfg.rollout_steps, 1)
            self._check_weights()
        if not self._finite_weights:
            raise ValueError("online learning gave non-finite weights")
        u = int(self.builder.act(x)[0])
        self.pending = (float(obs.stamp_s), float(obs.load_w), float(obs.pv_w))
        self.steps += 1
        return u

    def _reward(self, p_ewh_w: float) -> None:
        _, load_w, pv_w = self.pending
        self.builder.reward(np.atleast_1d(reward_kw(p_ewh_w, load_w, pv_w, self.p_c_kw,
                                                      self.cfg.reward_grid_weight)))  # Eq. 4
        self.pending = None

    def _check_weights(self) -> None:
        self._finite_weights = all(bool(torch.isfinite(p).all()) for p in self.ppo.model.parameters())

    # --- persistence ------------------------------------------------------------------------------

    def identity(self) -> dict:
        """What a saved state must match to be continued here."""
        return {"format": FORMAT, "architecture": self.cfg.architecture(),
                "config": dataclasses.asdict(self.cfg), "band": dataclasses.asdict(self.band)}

    def state_arrays(self) -> dict[str, np.ndarray]:
        """The complete learner state as named numpy arrays (for ewh_control.agent.state_file)."""
        out = {f"ppo.{k}": v.numpy() for k, v in self.ppo.state_tensors().items()}
        out.update({f"rollout.{k}": v.numpy() for k, v in self.builder.state_tensors().items()})
        out["mu_history_c"] = np.empty(0) if self.mu_history_c is None else self.mu_history_c.copy()
        out["pending"] = np.empty(0) if self.pending is None else np.array(self.pending)
        out["counters"] = np.array([self.steps, self.updates, self.estimated_rewards], dtype=np.int64)
        out["identity"] = np.frombuffer(json.dumps(self.identity(), sort_keys=True).encode(), np.uint8)
        return out

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Continue from `state_arrays()` of an earlier run; ValueError if it does not fit."""
        try:
            saved = json.loads(bytes(np.asarray(arrays["identity"], dtype=np.uint8)).decode())
        except (KeyError, ValueError) as err:
            raise ValueError(f"no online-learner state in it ({err})") from None
        if saved.get("format") != FORMAT:
            raise ValueError(f"learner state format {saved.get('format')!r}, expected {FORMAT!r}")
        mine = self.identity()
        for key in ("architecture", "config", "band"):
            diff = sorted(k for k in set(mine[key]) | set(saved.get(key, {}))
                          if mine[key].get(k) != saved.get(key, {}).get(k))
            if diff:
                theirs = {k: saved.get(key, {}).get(k) for k in diff}
                ours = {k: mine[key].get(k) for k in diff}
                raise ValueError(f"learner state of another {key}: saved {theirs}, this "
                                 f"controller's checkpoint has {ours}")
        try:
            ppo = PPO(self.cfg, self.band, [self.sampling_seed])  # fill a new one: all or nothing
            ppo.load_state_tensors({k[4:]: torch.from_numpy(np.array(v)) for k, v in arrays.items()
                                    if k.startswith("ppo.")})
            builder = RolloutBuilder.from_state_tensors(
                ppo, {k[8:]: torch.from_numpy(np.array(v)) for k, v in arrays.items()
                      if k.startswith("rollout.")})
            mu, pending = np.array(arrays["mu_history_c"], float), np.array(arrays["pending"], float)
            steps, updates, estimated = (int(c) for c in arrays["counters"])
        except (KeyError, RuntimeError, TypeError, ValueError) as err:
            raise ValueError(f"unusable online-learner state ({err})") from None
        unrewarded = len(builder.u) - len(builder.reward_kw)
        if mu.shape not in ((0,), (4,)) or pending.shape not in ((0,), (3,)) or \
                unrewarded != (pending.size == 3) or builder.n_steps != self.cfg.rollout_steps:
            raise ValueError("inconsistent online-learner state (history, pending step or rollout)")
        self.ppo, self.builder = ppo, builder
        self.mu_history_c = mu if mu.size else None
        self.pending = tuple(float(v) for v in pending) if pending.size else None
        self.steps, self.updates, self.estimated_rewards = steps, updates, estimated
        self._check_weights()


class PeriodPower:
    """Mean element power of a wall-clock period from the bridge's heater records (pure).

    Each record gives the measured element power, or, when the bridge has no power reading, the
    relay state x rated_power_w; the value is held until the next record (at most `hold_s`), and
    a period counts only when records cover `min_coverage` of it. Time-weighted as the tariff
    monitor meters the heater (tariff_monitor.live), so reward and meter see the same P_EWH.
    """

    def __init__(self, hold_s: float, keep_s: float, rated_power_w: float, min_coverage: float = 0.5):
        self.signal = HeldSignal(hold_s, keep_s)
        self.rated_power_w, self.min_coverage = rated_power_w, min_coverage

    def add(self, stamp_s: float, p_ewh_w: float, relay_on: float) -> None:
        value = p_ewh_w if math.isfinite(p_ewh_w) else relay_on * self.rated_power_w
        if math.isfinite(value):
            self.signal.add(stamp_s, value)

    def mean_w(self, start_s: float, end_s: float) -> float:
        """Mean power over [start_s, end_s) [W]; NaN when the records cover too little of it."""
        mean, coverage = self.signal.mean(start_s, end_s)
        return mean if coverage >= self.min_coverage else math.nan
