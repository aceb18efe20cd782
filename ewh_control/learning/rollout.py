"""One PPO rollout built step by step: the trainer's loop and the agent node's online learning share it.

Per step k, for A agents x E envs (rows agent-major, as EWHVecEnv lays them out):
  act(x_k)       the state Eq. 7 at the step's start -> u_k sampled from each agent's policy, with the
                 uniform drawn for this step at the rollout's start (so the node and the trainer
                 consume an agent's random stream identically);
  reward(r_k)    the step's reward Eq. 4, known once the step has run;
  finish(x_K)    after the last step, with the state that follows it: the Rollout and V(x_K) for GAE.
The backup H (Eq. 10) is applied by the caller to u_k; PPO learns from the policy's own u_k.
The policy is fixed during a rollout (the update follows it), so act samples through a numpy copy
of the actors (ewh_control.learning.numpy_policy, the agent node's greedy forward): a step then
costs a few numpy calls instead of ~30 torch calls. Its P(u=1) equals the torch actor's to float
round-off (~1e-7), so an action differs from torch's only where a uniform falls in between.
Everything a restart needs is in state_tensors(), so online learning can persist every quarter.
"""

from __future__ import annotations

import numpy as np
import torch

from ewh_control.learning.env import actor_input, critic_input
from ewh_control.learning.numpy_policy import NumpyPolicy
from ewh_control.learning.ppo import PPO, Rollout


def agent_view(x: np.ndarray, n_agents: int) -> torch.Tensor:
    """(N, f) env rows, agent-major, -> (A, E, f) float32."""
    return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)).view(n_agents, -1, x.shape[1])


def sampling_policy(ppo: PPO) -> NumpyPolicy:
    """A copy of the agents' actors as they are now, in numpy, for one rollout's act steps."""
    layers = [(layer.weight.detach().numpy().copy(), layer.bias.detach().numpy().copy())
              for layer in ppo.model.actor.layers]
    return NumpyPolicy(ppo.cfg, ppo.band, layers, agents=True)


class RolloutBuilder:
    """The steps of one rollout of `n_steps` for every agent and env of `ppo`."""

    def __init__(self, ppo: PPO, n_steps: int, n_envs_per_agent: int):
        if n_steps < 1:
            raise ValueError(f"rollout n_steps must be >= 1, got {n_steps}")
        self.ppo, self.n_steps = ppo, n_steps
        self.uniform = ppo.sample_uniforms(n_steps, n_envs_per_agent)  # (T, A, E)
        self.policy = sampling_policy(ppo)
        self.x_actor: list[torch.Tensor] = []
        self.x_critic: list[torch.Tensor] = []
        self.u: list[torch.Tensor] = []
        self.reward_kw: list[torch.Tensor] = []

    @property
    def steps(self) -> int:
        """Steps acted on so far."""
        return len(self.u)

    @property
    def full(self) -> bool:
        return len(self.reward_kw) == self.n_steps

    def act(self, x_state: np.ndarray) -> np.ndarray:
        """u_k (int8, one per env row) for the Eq. 7 states x_state (N, 10) of step k."""
        if len(self.u) != len(self.reward_kw):
            raise RuntimeError("RolloutBuilder.act: the previous step's reward is missing")
        if self.steps == self.n_steps:
            raise RuntimeError("RolloutBuilder.act: the rollout is full; finish() it")
        a_n = self.ppo.n_agents
        cfg = self.ppo.cfg
        xa = agent_view(actor_input(x_state, self.ppo.band, cfg.actor_net_load), a_n)
        # u = 1 where the step's uniform < P(u=1), as PPO.act samples
        u = (self.uniform[self.steps].numpy() < self.policy.probabilities(xa.numpy())).astype(np.float32)
        self.x_actor.append(xa)
        self.x_critic.append(agent_view(critic_input(x_state, cfg.critic_extra_state), a_n))
        self.u.append(torch.from_numpy(u))
        return u.reshape(-1).astype(np.int8)

    def reward(self, reward_kw: np.ndarray) -> None:
        """The reward Eq. 4 of the step just acted on, one per env row."""
        if len(self.reward_kw) != len(self.u) - 1:
            raise RuntimeError("RolloutBuilder.reward: no step is waiting for its reward")
        r = torch.from_numpy(np.asarray(reward_kw, dtype=np.float32).copy())
        self.reward_kw.append(r.view(self.ppo.n_agents, -1))

    def finish(self, x_next_state: np.ndarray) -> tuple[Rollout, torch.Tensor]:
        """The rollout of the steps taken (all rewarded) and V of the state that follows them."""
        if not self.reward_kw or len(self.reward_kw) != len(self.u):
            raise RuntimeError("RolloutBuilder.finish: every step needs its reward first")
        with torch.no_grad():
            next_value = self.ppo.model.critic(agent_view(critic_input(x_next_state,
                                                                       self.ppo.cfg.critic_extra_state),
                                                          self.ppo.n_agents))
        rollout = Rollout(torch.stack(self.x_actor), torch.stack(self.x_critic),
                          torch.stack(self.u), torch.stack(self.reward_kw))
        return rollout, next_value

    # --- persistence: a restarted agent continues the rollout where it stopped ------------------

    def state_tensors(self) -> dict[str, torch.Tensor]:
        out = {"uniform": self.uniform.clone(), "n_steps": torch.tensor([self.n_steps])}
        for name in ("x_actor", "x_critic", "u", "reward_kw"):
            items = getattr(self, name)
            if items:
                out[name] = torch.stack(items)
        return out

    @classmethod
    def from_state_tensors(cls, ppo: PPO, tensors: dict[str, torch.Tensor]) -> "RolloutBuilder":
        builder = cls.__new__(cls)
        builder.ppo, builder.n_steps = ppo, int(tensors["n_steps"][0])
        builder.uniform = tensors["uniform"].clone()
        builder.policy = sampling_policy(ppo)
        if tuple(builder.uniform.shape[:2]) != (builder.n_steps, ppo.n_agents):
            raise ValueError(f"rollout state: uniforms of shape {tuple(builder.uniform.shape)} do "
                             f"not fit {builder.n_steps} steps of {ppo.n_agents} agent(s)")
        for name in ("x_actor", "x_critic", "u", "reward_kw"):
            setattr(builder, name, list(tensors[name].clone()) if name in tensors else [])
        if not 0 <= len(builder.u) - len(builder.reward_kw) <= 1:
            raise ValueError("rollout state: actions and rewards do not pair up")
        return builder
