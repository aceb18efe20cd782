"""PPO pieces (Eq. 11-15), the expert actor's structure, batched agents, and that it learns."""

import numpy as np
import pytest
import torch

from ewh_control.learning.env import EWHVecEnv
from ewh_control.learning.ppo import PPO, PPOConfig, Rollout, gae, log_prob_entropy
from ewh_control.learning.train import collect
from ewh_sim.comfort import ComfortBand
from ewh_sim.datasets import builtin_house

BAND = ComfortBand()


def test_gae_is_the_discounted_sum_of_td_errors():
    """Eq. 14: A_t = sum_l (gamma lambda)^l delta_{t+l}, delta by Eq. 15, bootstrapped at the end."""
    g = torch.Generator().manual_seed(0)
    reward, value = torch.randn(7, 2, 3, generator=g), torch.randn(7, 2, 3, generator=g)
    next_value = torch.randn(2, 3, generator=g)
    gamma, lam = 0.9, 0.8
    adv, target = gae(reward, value, next_value, gamma, lam)
    values = torch.cat([value, next_value.unsqueeze(0)])
    delta = reward + gamma * values[1:] - values[:-1]
    for t in range(7):
        expected = sum((gamma * lam) ** j * delta[t + j] for j in range(7 - t))
        torch.testing.assert_close(adv[t], expected)
    torch.testing.assert_close(target, adv + value)


def test_log_probabilities_and_gradients_are_finite_where_the_backup_forces():
    logit = torch.tensor([50.0, -50.0, 0.3, 0.0], requires_grad=True)
    forced = torch.tensor([0.0, 1.0, -1.0, 1.0])  # off at T_max, on at T_min, free, on
    u = torch.tensor([0.0, 1.0, 1.0, 1.0])
    lp, entropy = log_prob_entropy(logit, forced, u)
    assert lp[[0, 1, 3]].eq(0).all() and entropy[[0, 1, 3]].eq(0).all()
    torch.testing.assert_close(lp[2], torch.nn.functional.logsigmoid(torch.tensor(0.3)))
    (lp.sum() + entropy.sum()).backward()
    assert torch.isfinite(logit.grad).all() and logit.grad[[0, 1, 3]].eq(0).all()


@pytest.mark.parametrize("blend, touched", [(False, range(20, 24)), (True, range(18, 26))])
def test_the_hour_selects_the_sub_network(blend, touched):
    """Changing sub-network 5 changes the policy at hour 5 only (and, blended, its neighbours' halves)."""
    ppo = PPO(PPOConfig(expert_blend_hours=blend), BAND, seeds=[3])
    x = torch.stack([torch.full((96,), 50.0), torch.full((96,), 50.0), torch.full((96,), 0.6),
                     torch.full((96,), 0.4), torch.arange(96.0)], dim=1).view(1, 96, 5)
    before = ppo.model.actor(x)[0]
    with torch.no_grad():
        ppo.model.actor.layers[2].bias[0, 5] += 1.0
    changed = (ppo.model.actor(x)[0] != before).view(-1).nonzero().view(-1).tolist()
    assert changed == list(touched)


@pytest.mark.parametrize("actor", ["expert", "fc"])
def test_the_entropy_statistic_is_the_entropy_of_the_policy(actor):
    """The output layer zeroed and its bias set per agent: the policy is P(u=1) = sigmoid(b) wherever
    it is free, so update()'s entropy statistic must be -(p ln p + (1 - p) ln(1 - p)) per agent, and 0
    for an agent whose every state the expert's backup neuron forces (T_b below T_min). A zero
    learning rate keeps the policy fixed through the update."""
    import math

    from ewh_control.learning.ppo import Rollout

    biases = [-2.0, 0.0, 1.5]
    cfg = PPOConfig(actor=actor, rollout_steps=48, update_epochs=2, minibatches=4, learning_rate=0.0)
    ppo = PPO(cfg, BAND, seeds=[0, 1, 2])
    with torch.no_grad():
        ppo.model.actor.layers[2].weight.zero_()
        for a, b in enumerate(biases):
            ppo.model.actor.layers[2].bias[a] = b
    g = torch.Generator().manual_seed(4)
    n_steps, n_agents = 48, len(biases)
    t_b = 46.0 + 8.0 * torch.rand(n_steps, n_agents, 1, generator=g)  # inside the band: free
    t_b[:, 2] = 40.0                                                   # agent 2: below T_min
    t_b[:24, 0] = 40.0                                                 # agent 0: half below
    x_actor = torch.stack([t_b, torch.full_like(t_b, 50.0), torch.full_like(t_b, 0.5),
                           torch.full_like(t_b, 0.3),
                           torch.arange(n_steps, dtype=torch.float32).view(-1, 1, 1).expand_as(t_b)], dim=-1)
    u = (torch.rand(n_steps, n_agents, 1, generator=g) < 0.5).float()
    u[:, 2] = 1.0  # what the backup forces
    u[:24, 0] = 1.0
    rollout = Rollout(x_actor, torch.randn(n_steps, n_agents, 1, 9, generator=g), u,
                      torch.randn(n_steps, n_agents, 1, generator=g))
    stats = ppo.update(rollout, torch.zeros(n_agents, 1))

    def bernoulli_entropy(b: float) -> float:
        p = 1.0 / (1.0 + math.exp(-b))
        return -(p * math.log(p) + (1.0 - p) * math.log(1.0 - p))

    free = [bernoulli_entropy(b) for b in biases]
    expected = list(free)
    if actor == "expert":
        expected[0] = free[0] / 2  # half its states forced: no choice, no entropy
        expected[2] = 0.0
    np.testing.assert_allclose(stats["entropy"], expected, rtol=1e-5, atol=1e-7)
    # Over the states H leaves free both actors' entropy is the policy's; forced_frac says how many.
    np.testing.assert_allclose(stats["free_entropy"][:2], free[:2], rtol=1e-5)
    assert np.isnan(stats["free_entropy"][2])
    np.testing.assert_allclose(stats["forced_frac"], [0.5, 0.0, 1.0])
    assert expected[1] == pytest.approx(math.log(2))  # p = 0.5: the most uncertain policy


def _summer_env(n: int, days: int = 10) -> EWHVecEnv:
    return EWHVecEnv([builtin_house("training").window(96 * 160, 96 * days)] * n)


def test_batched_agents_learn_as_they_would_alone():
    cfg = PPOConfig(rollout_steps=96, update_epochs=2, minibatches=2)
    alone, batch = PPO(cfg, BAND, seeds=[5]), PPO(cfg, BAND, seeds=[5, 6, 7])
    for ppo, env in ((alone, _summer_env(1, 2)), (batch, _summer_env(3, 2))):
        for _ in range(2):
            ppo.update(*collect(ppo, env, 96)[:2])
    for (name, p1), p3 in zip(alone.model.named_parameters(), batch.model.parameters()):
        torch.testing.assert_close(p1[0], p3[0], rtol=1e-6, atol=1e-7, msg=name)
        assert not torch.equal(p3[0], p3[1])


def test_ppo_improves_the_mean_reward():
    """Two seeded agents on ten June days, looped: the last loops earn clearly more than the first.

    A larger learning rate than the default makes the short run informative; single loops are
    noisy, so the two agents' mean over the last four of twelve loops is compared with their first
    (+0.009 kW; with the advantage sign flipped, learning the wrong way, the reward falls).
    """
    torch.set_num_threads(1)
    cfg = PPOConfig(rollout_steps=240, learning_rate=3e-3)
    ppo, env = PPO(cfg, BAND, seeds=[11, 12]), _summer_env(2)
    per_loop = []
    for _ in range(12):
        rewards = []
        for _ in range(env.n_steps // cfg.rollout_steps):
            rollout, next_value, _ = collect(ppo, env, cfg.rollout_steps)
            ppo.update(rollout, next_value)
            rewards.append(rollout.reward_kw.mean((0, 2)))
        per_loop.append(torch.stack(rewards).mean(0).numpy())
    first, last = per_loop[0].mean(), np.mean(per_loop[-4:])
    assert last > first + 0.005, (per_loop[0], per_loop[-4:])


def test_a_shared_head_trains_one_output_layer_for_all_hours():
    """While shared (pre-training), the 24 hourly output layers start and stay equal (and learn);
    afterwards (online) each hour learns its own from there."""
    cfg = PPOConfig(rollout_steps=96, update_epochs=2, minibatches=2)
    ppo, env = PPO(cfg, BAND, seeds=[4, 5]), _summer_env(2, 2)
    head = ppo.model.actor.layers[2]
    start = head.weight.detach().clone()
    assert torch.equal(start, start[:, :1].expand_as(start))
    ppo.share_hour_heads = True
    ppo.update(*collect(ppo, env, 96)[:2])
    w = head.weight.detach()
    assert torch.equal(w, w[:, :1].expand_as(w)) and not torch.equal(w, start)
    assert torch.equal(head.bias.detach(), head.bias.detach()[:, :1].expand_as(head.bias))
    ppo.share_hour_heads = False
    ppo.update(*collect(ppo, env, 96)[:2])
    assert not torch.equal(head.weight.detach(), head.weight.detach()[:, :1].expand_as(w))


def test_several_envs_per_agent_share_one_agent():
    cfg = PPOConfig(rollout_steps=48, envs_per_agent=2, update_epochs=1)
    ppo, env = PPO(cfg, BAND, seeds=[1, 2]), _summer_env(4, 1)
    before = [p.detach().clone() for p in ppo.model.parameters()]
    rollout, next_value, trace = collect(ppo, env, 48)
    assert rollout.x_actor.shape == (48, 2, 2, 5) and next_value.shape == (2, 2)
    assert all(values.shape == (4, 48) for values in trace.values())
    ppo.update(rollout, next_value)
    assert all(not torch.equal(b, p) for b, p in zip(before, ppo.model.parameters()))


def test_update_statistics_match_an_independent_cleanrl_style_computation():
    """approx_kl, clip_frac, the losses and entropy averaged over every minibatch of every epoch,
    and explained variance, recomputed by a plain single-agent PPO loop (CleanRL's formulas) that
    replays the same minibatches; that it ends at the same weights shows it is the same update."""
    import copy

    cfg = PPOConfig(actor="fc", update_epochs=4, minibatches=2, learning_rate=0.1)
    g = torch.Generator().manual_seed(4)
    t_n = 24
    x_actor = torch.cat([45 + 10 * torch.rand(t_n, 1, 1, 2, generator=g), torch.rand(t_n, 1, 1, 2, generator=g),
                         torch.randint(0, 96, (t_n, 1, 1, 1), generator=g).float()], -1)
    x_critic = torch.cat([45 + 10 * torch.rand(t_n, 1, 1, 4, generator=g), 10 * torch.rand(t_n, 1, 1, 1, generator=g),
                          torch.rand(t_n, 1, 1, 4, generator=g)], -1)
    u = torch.randint(0, 2, (t_n, 1, 1), generator=g).float()
    reward = torch.randn(t_n, 1, 1, generator=g)
    next_value = torch.zeros(1, 1)
    ppo = PPO(cfg, BAND, seeds=[9])
    ref = copy.deepcopy(ppo)
    stats = ppo.update(Rollout(x_actor, x_critic, u, reward), next_value)

    xa, xc, uu = x_actor[:, 0, 0], x_critic[:, 0, 0], u[:, 0, 0]     # one agent, one env: (T, ...)
    with torch.no_grad():
        logit0 = ref.model.actor(xa.unsqueeze(0))[0][0]
        old_lp = uu * torch.nn.functional.logsigmoid(logit0) + (1 - uu) * torch.nn.functional.logsigmoid(-logit0)
        values = ref.model.critic(xc.unsqueeze(0))[0]
    adv, returns = gae(reward, values.view(t_n, 1, 1), next_value, cfg.gamma, cfg.gae_lambda)
    adv, returns = adv.view(-1), returns.view(-1)
    y, y_pred = returns.numpy().astype(np.float64), values.numpy().astype(np.float64)
    assert stats["explained_variance"][0] == pytest.approx(1 - np.var(y - y_pred) / np.var(y), rel=1e-6)

    kls, clips, pls, vls, ents = [], [], [], [], []
    size = t_n // cfg.minibatches
    for _ in range(cfg.update_epochs):
        order = torch.randperm(t_n, generator=ref.generators[0])
        for m in range(cfg.minibatches):
            i = order[m * size:(m + 1) * size]
            logit = ref.model.actor(xa[i].unsqueeze(0))[0][0]
            p = torch.sigmoid(logit)
            new_lp = torch.log(torch.where(uu[i] == 1, p, 1 - p))
            logratio = new_lp - old_lp[i]
            ratio = logratio.exp()
            mb_adv = (adv[i] - adv[i].mean()) / (adv[i].std() + 1e-8)
            clipped = torch.clamp(ratio, 1 - cfg.clip_eps, 1 + cfg.clip_eps)
            pg_loss = torch.max(-mb_adv * ratio, -mb_adv * clipped).mean()
            v_loss = ((ref.model.critic(xc[i].unsqueeze(0))[0] - returns[i]) ** 2).mean()
            entropy = -(p * torch.log(p) + (1 - p) * torch.log(1 - p)).mean()
            kls.append(((ratio - 1) - logratio).mean().item())
            clips.append(((ratio - 1.0).abs() > cfg.clip_eps).float().mean().item())
            pls.append(pg_loss.item())
            vls.append(v_loss.item())
            ents.append(entropy.item())
            ref.optimizer.zero_grad()
            (pg_loss - cfg.entropy_coef * entropy + cfg.value_coef * v_loss).backward()
            torch.nn.utils.clip_grad_norm_(ref.model.parameters(), cfg.max_grad_norm)
            ref.optimizer.step()
    for (name, p_lib), p_ref in zip(ppo.model.named_parameters(), ref.model.parameters()):
        torch.testing.assert_close(p_lib, p_ref, rtol=1e-4, atol=1e-5, msg=name)
    assert 0 < np.mean(clips) < 1 and np.mean(kls) > 0 and clips[-1] != np.mean(clips)  # not trivial
    for name, expected in (("approx_kl", kls), ("clip_frac", clips), ("policy_loss", pls),
                           ("value_loss", vls), ("entropy", ents)):
        assert stats[name].shape == (1,)
        assert stats[name][0] == pytest.approx(np.mean(expected), rel=1e-4, abs=1e-7), name
