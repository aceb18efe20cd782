"""End-to-end PPO training speed and learned reward: this trainer vs Stable-Baselines3, side by side.

    .venv/bin/python bench/ppo_vs_sb3.py [--days 60] [--agents 50]

Both learn on the first DAYS days of the `training` house with the same PPO hyper-parameters
(PPOConfig defaults: 480-step rollouts, 4 minibatches, 8 epochs, clip 0.2, gamma = lambda = 0.99,
Adam 3e-4, entropy 0.01) and the same plant, backup and reward. SB3 runs its MlpPolicy (2 x 10
actor and 2 x 28 critic, ReLU, on the Eq. 7 state) on the Gymnasium env; ours runs the non-expert
(fc) and expert actors, one agent and AGENTS agents in one batch. Env-steps/s counts every
simulated quarter of every agent, rollouts and updates included. The learned mean reward (Eq. 4,
kW) is the greedy policy's on the same days after training. Prints only.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ewh_control.controllers import ComfortBand  # noqa: E402
from ewh_control.learning.env import EWHVecEnv, actor_input  # noqa: E402
from ewh_control.learning.gym_env import EWHGymEnv  # noqa: E402
from ewh_control.learning.ppo import PPO, PPOConfig  # noqa: E402
from ewh_control.learning.train import collect  # noqa: E402
from ewh_sim.datasets import builtin_house  # noqa: E402


def ours(cfg: PPOConfig, days: int, n_agents: int) -> tuple[float, float]:
    """(env-steps/s, greedy mean reward of agent 0) of this trainer."""
    house = builtin_house("training", days=days)
    env = EWHVecEnv([house] * n_agents)
    ppo = PPO(cfg, ComfortBand(), seeds=list(range(n_agents)))
    t0 = time.perf_counter()
    done = 0
    while done < env.n_steps:
        n = min(cfg.rollout_steps, env.n_steps - done)
        ppo.update(*collect(ppo, env, n)[:2])
        done += n
    rate = env.n_steps * n_agents / (time.perf_counter() - t0)
    env.reset()
    rewards = []
    for _ in range(env.n_steps):
        x = torch.tensor(actor_input(env.state(), ppo.band), dtype=torch.float32)
        u = ppo.act(x.view(n_agents, 1, 5), greedy=True)
        rewards.append(env.step(u.view(-1).numpy().astype(np.int8)).reward_kw[0])
    return rate, float(np.mean(rewards))


def sb3(cfg: PPOConfig, days: int) -> tuple[float, float]:
    """(env-steps/s, greedy mean reward) of Stable-Baselines3 PPO on the Gymnasium env."""
    from stable_baselines3 import PPO as SB3PPO

    env = EWHGymEnv("training", days=days)
    model = SB3PPO("MlpPolicy", env, n_steps=cfg.rollout_steps,
                   batch_size=cfg.rollout_steps // cfg.minibatches, n_epochs=cfg.update_epochs,
                   gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_eps,
                   ent_coef=cfg.entropy_coef, vf_coef=cfg.value_coef, learning_rate=cfg.learning_rate,
                   max_grad_norm=cfg.max_grad_norm, seed=0, device="cpu",
                   policy_kwargs={"net_arch": {"pi": [cfg.fc_actor_hidden] * 2,
                                               "vf": [cfg.critic_hidden] * 2},
                                  "activation_fn": torch.nn.ReLU})
    n = len(builtin_house("training", days=days))
    t0 = time.perf_counter()
    model.learn(total_timesteps=n)
    rate = n / (time.perf_counter() - t0)
    obs, _ = env.reset()
    rewards = []
    for _ in range(n):
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, _, _, _ = env.step(action)
        rewards.append(reward)
    return rate, float(np.mean(rewards))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--days", type=int, default=60, help="days of training data, one pass")
    parser.add_argument("--agents", type=int, default=50,
                        help="agents in the batched run (50: the grid's test phase, 10 seeds x 5 houses)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = [("sb3 PPO, MlpPolicy, 1 agent", *sb3(PPOConfig(actor="fc"), args.days))]
    for actor in ("fc", "expert"):
        for n in (1, args.agents):
            rows.append((f"ours, {actor} actor, {n} agent(s)", *ours(PPOConfig(actor=actor), args.days, n)))
    base = rows[0][1]
    print(f"{args.days} days of `training` ({args.days * 96} steps per agent)")
    print(f"{'trainer':36s} {'env-steps/s':>12s} {'x SB3':>7s} {'greedy mean reward kW':>22s}")
    for name, rate, reward in rows:
        print(f"{name:36s} {rate:12.0f} {rate / base:7.2f} {reward:+22.4f}")


if __name__ == "__main__":
    main()
