"""The rollout samples through a numpy copy of the actors: the same actions as the torch actor."""

import numpy as np
import pytest
import torch

from ewh_control.learning.env import EWHVecEnv, actor_input
from ewh_control.learning.ppo import PPO, PPOConfig, p_on
from ewh_control.learning.rollout import RolloutBuilder, agent_view
from ewh_sim.comfort import ComfortBand
from ewh_sim.datasets import builtin_house

BAND = ComfortBand()


@pytest.mark.parametrize("actor", ["expert", "fc"])
def test_rollout_actions_are_the_torch_actors_samples(actor):
    """Four agents with perturbed weights over 15 days: P(u=1) equal to round-off, and every
    action equal to torch's sample from the same uniform (an action could differ only where the
    uniform lies within round-off of P, which the check allows and reports)."""
    ppo = PPO(PPOConfig(actor=actor), BAND, seeds=[0, 1, 2, 3])
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for p in ppo.model.actor.parameters():
            p.add_(0.5 * torch.randn(p.shape, generator=g))
    env = EWHVecEnv([builtin_house("house1", days=15)] * 4)
    n = env.n_steps
    builder = RolloutBuilder(ppo, n, 1)
    near = 0
    for k in range(n):
        x = env.state()
        u = builder.act(x)
        with torch.no_grad():
            p_torch = p_on(*ppo.model.actor(agent_view(actor_input(x, BAND), 4))).view(-1).numpy()
        p_numpy = builder.policy.probabilities(builder.x_actor[-1].numpy()).reshape(-1)
        np.testing.assert_allclose(p_numpy, p_torch, rtol=0, atol=2e-6)
        uniform = builder.uniform[k].reshape(-1).numpy()
        sure = np.abs(uniform - p_torch) > 2e-6
        near += int((~sure).sum())
        assert (u[sure] == (uniform < p_torch)[sure]).all()
        builder.reward(env.step(u).reward_kw)
    assert near <= 2, f"{near} uniforms within round-off of P(u=1)"
    assert 0 < np.mean(torch.stack(builder.u).numpy()) < 1
