"""PPO learning curves and training speed: this trainer vs Stable-Baselines3, side by side.

    .venv/bin/python bench/ppo_vs_sb3.py [--days 20] [--first-day 120] [--passes 12]
                                         [--eval-every 3] [--agents 10] [--sb3-envs 4]

Every trainer learns on the same DAYS days of the `training` house (from day FIRST_DAY, looped
PASSES times) with the same PPO hyper-parameters (PPOConfig defaults: 480-step rollouts per env,
4 minibatches, 8 epochs, clip 0.2, gamma = lambda = 0.99, Adam at learning rate 1e-3, entropy
0.01, value 0.5, gradient norm 0.5) and the same plant, backup H (Eq. 10) and reward (Eq. 4).
SB3 runs its MlpPolicy (2 x 10 actor and 2 x 28 critic, ReLU, on the Eq. 7 state) on the
Gymnasium env; ours runs the non-expert (fc) and the expert actor.

Two comparisons, reported apart:
- per agent: SB3 with one env beside one agent of ours;
- batched: SB3 with SB3_ENVS envs in a DummyVecEnv (one agent, SB3_ENVS x the samples per
  rollout, minibatches scaled to stay 4) beside AGENTS independent agents of ours in one batch.
Learning curve: the greedy policy's mean reward (kW) over the DAYS days from a fresh tank, before
training and after every EVAL_EVERY passes (ours batched: the mean over its agents), beside the
hysteresis controller HC on the same days. Speed: env-steps/s from the process CPU time of the
training calls only (evaluation excluded), every env or agent counted; the trainers take turns
chunk by chunk, so drift of a shared machine enters all of them alike. Prints only.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ewh_control.control.rules import HysteresisController  # noqa: E402
from ewh_control.learning.env import EWHVecEnv, actor_input, run_controllers  # noqa: E402
from ewh_control.learning.gym_env import EWHGymEnv  # noqa: E402
from ewh_control.learning.mdp import reward_kw  # noqa: E402
from ewh_control.learning.ppo import PPO, PPOConfig  # noqa: E402
from ewh_control.learning.train import collect  # noqa: E402
from ewh_sim.comfort import ComfortBand  # noqa: E402
from ewh_sim.datasets import builtin_house  # noqa: E402


class Ours:
    """A agents of this trainer on one env each, trained `steps` per agent at a time."""

    def __init__(self, actor: str, house, n_agents: int):
        self.cfg = PPOConfig(actor=actor)
        self.house, self.n = house, n_agents
        self.env = EWHVecEnv([house] * n_agents)
        self.ppo = PPO(self.cfg, ComfortBand(), seeds=list(range(n_agents)))

    def train(self, steps: int) -> None:
        for _ in range(steps // self.cfg.rollout_steps):
            self.ppo.update(*collect(self.ppo, self.env, self.cfg.rollout_steps)[:2])

    def greedy_reward(self) -> float:
        env = EWHVecEnv([self.house] * self.n)
        rewards = []
        for _ in range(env.n_steps):
            x = torch.from_numpy(actor_input(env.state(), self.ppo.band).astype(np.float32))
            u = self.ppo.act(x.view(self.n, 1, 5), greedy=True)
            rewards.append(env.step(u.view(-1).numpy().astype(np.int8)).reward_kw)
        return float(np.mean(rewards))


class SB3:
    """Stable-Baselines3 PPO on `n_envs` Gymnasium envs of the house (one agent)."""

    def __init__(self, house, n_envs: int):
        from stable_baselines3 import PPO as SB3PPO
        from stable_baselines3.common.env_util import make_vec_env

        cfg = PPOConfig(actor="fc")
        self.house, self.n = house, n_envs
        env = make_vec_env(lambda: EWHGymEnv(house), n_envs=n_envs, seed=0)
        self.model = SB3PPO("MlpPolicy", env, n_steps=cfg.rollout_steps,
                            batch_size=cfg.rollout_steps * n_envs // cfg.minibatches,
                            n_epochs=cfg.update_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda,
                            clip_range=cfg.clip_eps, ent_coef=cfg.entropy_coef,
                            vf_coef=cfg.value_coef, learning_rate=cfg.learning_rate,
                            max_grad_norm=cfg.max_grad_norm, seed=0, device="cpu",
                            policy_kwargs={"net_arch": {"pi": [cfg.fc_actor_hidden] * 2,
                                                        "vf": [cfg.critic_hidden] * 2},
                                           "activation_fn": torch.nn.ReLU})

    def train(self, steps: int) -> None:
        self.model.learn(total_timesteps=steps * self.n, reset_num_timesteps=False)

    def greedy_reward(self) -> float:
        env = EWHGymEnv(self.house)
        obs, _ = env.reset()
        rewards = []
        for _ in range(len(self.house)):
            action, _ = self.model.predict(obs, deterministic=True)
            obs, reward, _, _, _ = env.step(action)
            rewards.append(reward)
        return float(np.mean(rewards))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--days", type=int, default=20, help="days of training data (x 96 / 480 whole)")
    parser.add_argument("--first-day", type=int, default=120, help="first day of the window in `training`")
    parser.add_argument("--passes", type=int, default=12, help="passes over the days (the budget)")
    parser.add_argument("--eval-every", type=int, default=3, help="passes between curve points")
    parser.add_argument("--agents", type=int, default=10, help="agents of ours in the batched run")
    parser.add_argument("--sb3-envs", type=int, default=4, help="SB3 vectorised envs in the batched run")
    args = parser.parse_args()
    torch.set_num_threads(1)
    house = builtin_house("training").window(96 * args.first_day, 96 * args.days)
    if len(house) % PPOConfig().rollout_steps:
        parser.error(f"--days x 96 must be a multiple of {PPOConfig().rollout_steps}")
    trainers = {
        "sb3 PPO MlpPolicy, 1 env": SB3(house, 1),
        "ours, fc actor, 1 agent": Ours("fc", house, 1),
        "ours, expert actor, 1 agent": Ours("expert", house, 1),
        f"sb3 PPO MlpPolicy, {args.sb3_envs} envs": SB3(house, args.sb3_envs),
        f"ours, fc actor, {args.agents} agents": Ours("fc", house, args.agents),
        f"ours, expert actor, {args.agents} agents": Ours("expert", house, args.agents),
    }
    curves = {name: [t.greedy_reward()] for name, t in trainers.items()}
    cpu = dict.fromkeys(trainers, 0.0)
    for _ in range(args.passes // args.eval_every):
        for name, t in trainers.items():  # take turns: drift hits every trainer alike
            start = time.process_time()
            t.train(args.eval_every * len(house))
            cpu[name] += time.process_time() - start
            curves[name].append(t.greedy_reward())
    hc_env = EWHVecEnv([house])
    p_hc = run_controllers(hc_env, [HysteresisController()], len(house))["p_ewh_w"][0]
    hc = float(reward_kw(p_hc, hc_env.load_w[0], hc_env.pv_w[0], hc_env.p_c_kw).mean())

    steps = args.passes // args.eval_every * args.eval_every * len(house)
    print(f"{args.days} days of `training` from day {args.first_day}, {steps} steps per env or agent; "
          f"HC's mean reward {hc:+.4f} kW")
    points = [f"{p * args.eval_every:>3d}" for p in range(len(curves[next(iter(curves))]))]
    print(f"greedy mean reward (kW) after N passes: {'':14s}" + "".join(f"{p:>9s}" for p in points))
    for name, curve in curves.items():
        print(f"  {name:52s}" + "".join(f"{r:+9.4f}" for r in curve))
    print(f"speed (env-steps/s, process CPU time of training only){'':8s}{'steps/s':>10s} {'x SB3':>7s}")
    names = list(trainers)
    for group in (names[:3], names[3:]):  # per agent; batched
        base = trainers[group[0]].n * steps / cpu[group[0]]
        for name in group:
            rate = trainers[name].n * steps / cpu[name]
            print(f"  {name:60s}{rate:10.0f} {rate / base:7.2f}")


if __name__ == "__main__":
    main()
