"""PPO for the EWH (paper Sec. 2.3), for A independent agents trained side by side in one batch.

Reads top to bottom in the paper's order: the networks (critic on Eq. 17; the non-expert fully
connected actor and the expert actor on Eq. 16, whose final neuron is the backup controller
Eq. 10; their hyper-parameters, PPOConfig, live torch-free in ewh_control.learning.config), the
rollout, GAE (Eq. 14-15) and the clipped actor objective (Eq. 11, ratio Eq. 13) with the critic
objective (Eq. 12).

Every agent has its own weights, Adam moments and random generator: parameters are stacked with a
leading agent dimension and every layer is a batched matmul, so A agents cost about one agent's
Python overhead. Adam is element-wise and gradient clipping is done per agent, so an agent learns
exactly as it would alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from ewh_control.learning.config import N_HOURS, QUARTERS_PER_HOUR, PPOConfig
from ewh_sim.comfort import ComfortBand

# --- Networks ----------------------------------------------------------------------------------

class StackedLinear(nn.Module):
    """`shape[0]` agents' (and optionally hours') independent Linear layers: weight (*shape, in, out)."""

    def __init__(self, shape: tuple[int, ...], n_in: int, n_out: int, gain: float):
        super().__init__()
        self.gain = gain
        self.weight = nn.Parameter(torch.zeros(*shape, n_in, n_out))
        self.bias = nn.Parameter(torch.zeros(*shape, n_out))

    def init_agent(self, a: int, generator: torch.Generator) -> None:
        """CleanRL's init (orthogonal weights, zero bias) for agent a, from that agent's generator."""
        w = self.weight.data[a].reshape(-1, *self.weight.shape[-2:])
        for block in w:  # one (in, out) matrix per hour, or just one
            nn.init.orthogonal_(block.T, gain=self.gain, generator=generator)

    def forward(self, x: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
        """Agent layer: x (A, B, in) -> (A, B, out). Hourly layer: x (A, B, K, in) and the
        sub-network of each of the K slots, rows (A, B, K) = agent * 24 + hour, -> (A, B, K, out),
        each slot through its hour's weights (gathered per sample: 2 of 24 sub-networks run
        instead of all of them; a dense pass over all 24 measured slower)."""
        if rows is None:
            return torch.baddbmm(self.bias.unsqueeze(1), x, self.weight)
        n_in, n_out = self.weight.shape[-2:]
        flat = rows.reshape(-1)
        w = self.weight.reshape(-1, n_in * n_out).index_select(0, flat).view(*rows.shape, n_in, n_out)
        b = self.bias.reshape(-1, n_out).index_select(0, flat).view(*rows.shape, n_out)
        return (x.unsqueeze(-1) * w).sum(-2) + b


def _scaled_temperature(t_c: torch.Tensor, band: ComfortBand) -> torch.Tensor:
    """0 at T_min, 1 at T_max: a unit-free temperature, so weights transfer between bands."""
    return (t_c - band.t_min_c) / (band.t_max_c - band.t_min_c)


def _two_hidden_layers(shape: tuple, n_in: int, first: int, second: int,
                       out_gain: float) -> nn.ModuleList:
    """Stacked n_in -> first -> second -> 1, init gain sqrt(2) for the ReLU layers, `out_gain` last."""
    return nn.ModuleList([StackedLinear(shape, n_in, first, math.sqrt(2)),
                          StackedLinear(shape, first, second, math.sqrt(2)),
                          StackedLinear(shape, second, 1, out_gain)])


def _relu_mlp(layers: nn.ModuleList, x: torch.Tensor) -> torch.Tensor:
    """ReLU between the layers, linear output with its unit axis dropped."""
    x = F.relu(layers[0](x))
    x = F.relu(layers[1](x))
    return layers[2](x).squeeze(-1)


class Critic(nn.Module):
    """V(x) on the critic state Eq. 17: fully connected 2 x 28 ReLU (paper); with
    PPOConfig.critic_extra_state the 5 mdp.EXTRA_FIELDS (already unit-free) follow (issue #24)."""

    def __init__(self, n_agents: int, cfg: PPOConfig, band: ComfortBand):
        super().__init__()
        self.band = band
        h = cfg.critic_hidden
        self.layers = _two_hidden_layers((n_agents,), 14 if cfg.critic_extra_state else 9, h, h, 1.0)

    def forward(self, x_critic: torch.Tensor) -> torch.Tensor:
        """x_critic (A, B, 9): mu_t..mu_t3 [C], T_b - T_min [K], F_E, P_s, t_cos, t_sin (then the
        extra fields) -> (A, B)."""
        span = self.band.t_max_c - self.band.t_min_c
        x = torch.cat([_scaled_temperature(x_critic[..., :4], self.band),
                       x_critic[..., 4:5] / span, x_critic[..., 5:]], dim=-1)
        return _relu_mlp(self.layers, x)


def _actor_features(x_actor: torch.Tensor, band: ComfortBand) -> torch.Tensor:
    """Eq. 16 minus t, unit-free: (T_b, mu) scaled to the band, F_E, P_PV / F_P."""
    return torch.cat([_scaled_temperature(x_actor[..., :2], band), x_actor[..., 2:4]], dim=-1)


class FCActor(nn.Module):
    """Non-expert actor (Sec. 3.1): 2 x 10 ReLU on Eq. 16 (t scaled to [0, 1)), Bernoulli logit.

    It knows nothing of the backup: the environment's H (Eq. 10) overrides it, as in the paper.
    """

    def __init__(self, n_agents: int, cfg: PPOConfig, band: ComfortBand):
        super().__init__()
        self.band = band
        h = cfg.fc_actor_hidden
        self.layers = _two_hidden_layers((n_agents,), 5 + cfg.actor_net_load, h, h, 0.01)

    def forward(self, x_actor: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(logit, forced) with forced = -1 everywhere: the policy itself forces nothing."""
        x = torch.cat([_actor_features(x_actor, self.band), x_actor[..., 4:5] / 96.0,
                       x_actor[..., 5:]], dim=-1)
        logit = _relu_mlp(self.layers, x)
        return logit, torch.full_like(logit, -1.0)


class ExpertActor(nn.Module):
    """Expert actor (Sec. 2.3): 24 hourly output layers on a shared trunk, then the backup neuron.

    Eq. 16's inputs, unit-free ((T_b, mu) scaled to the band, F_E, P_PV/F_P, t / 96), pass a
    feature-extraction layer (5 -> expert_feature_width, ReLU) and a hidden layer
    (-> expert_hidden_width, ReLU) shared by all hours; hour h's own output layer (-> 1 logit z_h)
    completes its sub-network. "Time-steps close to each other have a similar policy": with
    expert_blend_hours the logit is interpolated linearly between the output layers of the two
    nearest hour centres (wrapping at midnight), so hour h dominates its own quarters and hands
    over smoothly to h +- 1; without it, hour h alone decides. Each sample gathers the output
    weights of its one or two hours; hours and blend weights are tabled per quarter t (a whole
    quarter 0..95, as the env gives). The final neuron is Eq. 10 applied to the probability:
    P(u=1) = H(T_b, sigmoid(z)), so P(u=1) = 1 at T_b <= T_min and 0 at T_b >= T_max; `forced`
    carries that decision. Issue #15's ablations (docs/learning.md): separate hourly layers 1-2
    without t, each learning from its own hour's samples only, lost to this layout over seeds;
    hourly output layers learned from the start settle on a time table that ignores PV, so with
    PPOConfig.expert_pretrain_shared_head pre-training keeps the 24 output layers equal (PPO
    averages their gradients, `PPO.share_hour_heads`) and each hour specialises online.
    """

    def __init__(self, n_agents: int, cfg: PPOConfig, band: ComfortBand):
        super().__init__()
        self.band, self.blend = band, cfg.expert_blend_hours
        f, h = cfg.expert_feature_width, cfg.expert_hidden_width
        self.layers = nn.ModuleList([StackedLinear((n_agents,), 5 + cfg.actor_net_load, f, math.sqrt(2)),
                                     StackedLinear((n_agents,), f, h, math.sqrt(2)),
                                     StackedLinear((n_agents, N_HOURS), h, 1, 0.01)])
        quarter = torch.arange(N_HOURS * QUARTERS_PER_HOUR, dtype=torch.float32)
        if self.blend:
            # Hour centres sit at quarter 4h + 1.5; s is the position between two centres.
            s = (quarter - 1.5) / QUARTERS_PER_HOUR
            h0 = torch.floor(s)
            w = (s - h0).unsqueeze(-1)
            h0 = h0.long() % N_HOURS
            hours = torch.stack([h0, (h0 + 1) % N_HOURS], dim=-1)
            mix = torch.cat([1 - w, w], dim=-1)
        else:
            hours = torch.div(quarter, QUARTERS_PER_HOUR, rounding_mode="floor").long().unsqueeze(-1)
            mix = torch.ones(hours.shape)
        # per quarter (96, K): the K hours' output layers of every agent (agent * 24 + hour), blends
        self.rows = torch.arange(n_agents).view(-1, 1, 1) * N_HOURS + hours
        self.mix = mix

    def forward(self, x_actor: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x_actor (A, B, 5) = Eq. 16 -> (logit (A, B), forced (A, B): 1 on, 0 off, -1 free)."""
        quarter = x_actor[..., 4].long()
        rows = self.rows.gather(1, quarter.unsqueeze(-1).expand(-1, -1, self.rows.shape[-1]))
        mix = self.mix[quarter]
        x = torch.cat([_actor_features(x_actor, self.band), x_actor[..., 4:5] / 96.0,
                       x_actor[..., 5:]], dim=-1)  # PPOConfig.actor_net_load's input last
        x = F.relu(self.layers[1](F.relu(self.layers[0](x))))
        x = x.unsqueeze(2).expand(-1, -1, rows.shape[-1], -1)
        logit = (self.layers[2](x, rows).squeeze(-1) * mix).sum(-1)
        t_b = x_actor[..., 0]  # the backup neuron, Eq. 10
        forced = torch.where(t_b <= self.band.t_min_c, 1.0,
                             torch.where(t_b >= self.band.t_max_c, 0.0, -1.0))
        return logit, forced


ACTORS = {"expert": ExpertActor, "fc": FCActor}  # one per config.ACTOR_KINDS


def p_on(logit: torch.Tensor, forced: torch.Tensor) -> torch.Tensor:
    """P(u=1): sigmoid(z) where the policy is free, the backup's 1 or 0 where it is forced."""
    return torch.where(forced >= 0, forced, torch.sigmoid(logit))


def log_prob_entropy(logit, forced, u) -> tuple[torch.Tensor, torch.Tensor]:
    """log pi(u|x) and the entropy of the Bernoulli policy, finite wherever pi(u|x) > 0.

    At a forced state log pi = 0 for the forced action (pi = 1) and the entropy is 0, computed
    without ever evaluating log(0); the free branch uses log-sigmoid of the logit.
    """
    free_lp = u * F.logsigmoid(logit) + (1 - u) * F.logsigmoid(-logit)
    is_forced = forced >= 0
    forced_lp = torch.where(u == forced, 0.0, -math.inf)
    p = torch.sigmoid(logit)
    free_entropy = -(p * F.logsigmoid(logit) + (1 - p) * F.logsigmoid(-logit))
    return (torch.where(is_forced, forced_lp, free_lp),
            torch.where(is_forced, torch.zeros_like(p), free_entropy))


class ActorCritic(nn.Module):
    """A agents' actors and critics; agent a is initialised from its own seed."""

    def __init__(self, cfg: PPOConfig, band: ComfortBand, seeds: list[int]):
        super().__init__()
        self.actor = ACTORS[cfg.actor](len(seeds), cfg, band)
        self.critic = Critic(len(seeds), cfg, band)
        for a, seed in enumerate(seeds):
            g = torch.Generator().manual_seed(int(seed))
            for layer in [*self.actor.layers, *self.critic.layers]:
                layer.init_agent(a, g)
        if cfg.actor == "expert" and cfg.expert_pretrain_shared_head:  # every hour starts as hour 0
            head = self.actor.layers[2]
            head.weight.data[:] = head.weight.data[:, :1]
            head.bias.data[:] = head.bias.data[:, :1]


# --- Rollout, GAE (Eq. 14-15) and the PPO update (Eq. 11-13) --------------------------------

@dataclass
class Rollout:
    """One rollout per agent, tensors of shape (T, A, E, ...): what the agents saw, did and got."""

    x_actor: torch.Tensor
    x_critic: torch.Tensor
    u: torch.Tensor
    reward_kw: torch.Tensor


def gae(reward, value, next_value, gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages by Eq. 14 with TD errors Eq. 15 (delta_t = r_t + gamma V(x_t+1) - V(x_t)).

    reward, value: (T, A, E); next_value: (A, E), V of the state after the rollout.
    A continuing task (the data year loops with the tank state kept), so nothing terminates and
    the last step bootstraps from V of the state after the rollout. Returns (advantages, V_targ).
    The backward recursion runs in numpy (float32, the same operations as torch's: equal bits), as
    480 steps of a few small torch calls cost ~6x more.
    """
    r, v = reward.numpy(), value.numpy()
    advantages = np.zeros_like(r)
    running = np.zeros_like(r[0])
    v_next = next_value.numpy()
    for t in reversed(range(r.shape[0])):
        delta = r[t] + gamma * v_next - v[t]
        running = delta + gamma * lam * running
        advantages[t] = running
        v_next = v[t]
    adv = torch.from_numpy(advantages)
    return adv, adv + value


def explained_variance(value: torch.Tensor, target: torch.Tensor) -> np.ndarray:
    """1 - Var[target - value] / Var[target] per agent (rows of (A, N)); NaN where Var[target] = 0."""
    value, target = value.double(), target.double()
    var = target.var(1, unbiased=False)
    out = 1 - (target - value).var(1, unbiased=False) / var
    return torch.where(var > 0, out, torch.nan).numpy()


class PPO:
    """A agents: their networks, one Adam over the stacked weights, one generator per agent."""

    def __init__(self, cfg: PPOConfig, band: ComfortBand, seeds: list[int]):
        self.cfg, self.band, self.seeds = cfg, band, list(seeds)
        self.n_agents = len(self.seeds)
        self.model = ActorCritic(cfg, band, self.seeds)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=cfg.learning_rate,
                                          eps=cfg.adam_eps)
        # Seeded apart from the weight init stream, so sampling is independent of initial weights.
        self.generators = [torch.Generator().manual_seed(int(s) + 1_000_003) for s in self.seeds]
        self.share_hour_heads = False  # expert: the trainer sets it in pre-training (one output layer)

    def sample_uniforms(self, n_steps: int, n_envs: int) -> torch.Tensor:
        """U(0, 1) for a rollout's action sampling, (n_steps, A, E): one draw per agent and rollout."""
        return torch.stack([torch.rand((n_steps, n_envs), generator=g) for g in self.generators], 1)

    @torch.no_grad()
    def act(self, x_actor: torch.Tensor, greedy: bool = False,
            uniform: torch.Tensor | None = None) -> torch.Tensor:
        """u ~ pi(.|x) per agent and env (or the likelier action if greedy), x_actor (A, E, 5).

        u = 1 where uniform < P(u=1); `uniform` (A, E) comes from sample_uniforms, or is drawn here.
        """
        logit, forced = self.model.actor(x_actor)
        p = p_on(logit, forced)
        if greedy:
            return torch.where(forced >= 0, forced, (p >= 0.5).float())
        if uniform is None:
            uniform = self.sample_uniforms(1, p.shape[1])[0]
        return (uniform < p).float()

    @torch.no_grad()
    def evaluate(self, x_actor, x_critic, u) -> tuple[torch.Tensor, torch.Tensor]:
        """log pi_old(u|x) and V(x) of a whole rollout in one pass (the policy is fixed during it)."""
        logit, forced = self.model.actor(x_actor)
        return log_prob_entropy(logit, forced, u)[0], self.model.critic(x_critic)

    def update(self, rollout: Rollout, next_value: torch.Tensor) -> dict[str, np.ndarray]:
        """Eq. 11-15 on one rollout; per-agent statistics (A,) as CleanRL and SB3 log them.

        approx_kl (the low-variance estimator E[(g - 1) - log g], g the ratio of Eq. 13),
        clip_frac (share of samples with |g - 1| > clip_eps), policy_loss (-Eq. 11), value_loss
        (Eq. 12) and entropy are means over every minibatch of every epoch, each taken before that
        minibatch's gradient step; explained_variance = 1 - Var[V_targ - V] / Var[V_targ] of the
        rollout's values before the update (NaN where V_targ is constant). forced_frac is the share
        of the rollout's states where the backup H decides (T_b outside the band) and free_entropy
        the mean entropy over the other states, comparable between the actors: `entropy` counts the
        expert's forced states as 0 (its loss term does too) and the fc actor's overridden ones.
        """
        cfg = self.cfg
        a_n = self.n_agents

        def flat(t: torch.Tensor) -> torch.Tensor:  # (T, A, E, ...) -> (A, T * E, ...)
            t = t.transpose(0, 1)
            return t.reshape(a_n, -1, *t.shape[3:])

        data = {"x_actor": flat(rollout.x_actor), "x_critic": flat(rollout.x_critic),
                "u": flat(rollout.u)}
        data["log_prob"], value = self.evaluate(data["x_actor"], data["x_critic"], data["u"])
        value = value.view(a_n, rollout.u.shape[0], -1).transpose(0, 1)  # back to (T, A, E)
        adv, v_targ = gae(rollout.reward_kw, value, next_value, cfg.gamma, cfg.gae_lambda)
        data["adv"], data["v_targ"] = flat(adv), flat(v_targ)
        n = data["u"].shape[1]
        size = n // cfg.minibatches
        rows = torch.arange(a_n).unsqueeze(1)
        sums = dict.fromkeys(("approx_kl", "clip_frac", "policy_loss", "value_loss", "entropy"),
                             torch.zeros(a_n, dtype=torch.float64))
        # Where the backup H (Eq. 10) decides, the expert's entropy is 0 by construction and the
        # fc actor's is overridden: free_entropy averages only the states H leaves free.
        t_b = data["x_actor"][..., 0]
        backup = (t_b <= self.band.t_min_c) | (t_b >= self.band.t_max_c)
        free_entropy_sum = torch.zeros(a_n, dtype=torch.float64)
        free_count = torch.zeros(a_n, dtype=torch.float64)
        for _ in range(cfg.update_epochs):
            order = torch.stack([torch.randperm(n, generator=g) for g in self.generators])
            for m in range(cfg.minibatches):
                idx = order[:, m * size:(m + 1) * size]
                mb = {k: v[rows, idx] for k, v in data.items()}
                logit, forced = self.model.actor(mb["x_actor"])
                new_lp, entropy = log_prob_entropy(logit, forced, mb["u"])
                log_ratio = new_lp - mb["log_prob"]
                ratio = log_ratio.exp()  # g_k of Eq. 13; exactly 1 where the backup forces u
                a_hat = mb["adv"]
                if cfg.normalize_advantages:
                    a_hat = (a_hat - a_hat.mean(1, keepdim=True)) / (a_hat.std(1, keepdim=True) + 1e-8)
                # Eq. 11 is maximised: minimise its negative, per agent, summed over agents.
                surrogate = torch.min(ratio * a_hat,
                                      ratio.clamp(1 - cfg.clip_eps, 1 + cfg.clip_eps) * a_hat)
                actor_loss = -surrogate.mean(1)
                critic_loss = ((self.model.critic(mb["x_critic"]) - mb["v_targ"]) ** 2).mean(1)  # Eq. 12
                loss = (actor_loss + cfg.value_coef * critic_loss
                        - cfg.entropy_coef * entropy.mean(1)).sum()
                with torch.no_grad():
                    for key, per_agent in (("approx_kl", ((ratio - 1) - log_ratio).mean(1)),
                                           ("clip_frac", ((ratio - 1).abs() > cfg.clip_eps).float().mean(1)),
                                           ("policy_loss", actor_loss), ("value_loss", critic_loss),
                                           ("entropy", entropy.mean(1))):
                        sums[key] = sums[key] + per_agent.double()
                    free = ~backup[rows, idx]
                    free_entropy_sum += (entropy * free).sum(1).double()
                    free_count += free.sum(1).double()
                self.optimizer.zero_grad(set_to_none=False)
                loss.backward()
                if self.share_hour_heads:  # one output layer for all hours: average their gradients
                    for p in self.model.actor.layers[2].parameters():
                        p.grad[:] = p.grad.mean(1, keepdim=True)
                self._clip_grad_per_agent()
                self.optimizer.step()
        stats = {k: (v / (cfg.update_epochs * cfg.minibatches)).numpy() for k, v in sums.items()}
        stats["free_entropy"] = (free_entropy_sum / free_count).numpy()  # NaN: H decided every state
        stats["forced_frac"] = backup.double().mean(1).numpy()
        stats["explained_variance"] = explained_variance(flat(value), data["v_targ"])
        return stats

    def _clip_grad_per_agent(self) -> None:
        """clip_grad_norm_ for each agent separately (params all lead with the agent dimension)."""
        params = list(self.model.parameters())
        sq = sum(p.grad.pow(2).reshape(self.n_agents, -1).sum(1) for p in params)
        scale = (self.cfg.max_grad_norm / (sq.sqrt() + 1e-6)).clamp(max=1.0)
        for p in params:
            p.grad.mul_(scale.view(-1, *([1] * (p.dim() - 1))))

    # --- state for checkpoints ---------------------------------------------------------------

    def state_tensors(self) -> dict[str, torch.Tensor]:
        """Weights, Adam state and generator states as named tensors (safetensors-ready)."""
        out = {f"model.{k}": v.detach().clone() for k, v in self.model.state_dict().items()}
        for name, p in self.model.named_parameters():
            for key, value in self.optimizer.state.get(p, {}).items():
                out[f"adam.{name}.{key}"] = value.detach().clone()
        for a, g in enumerate(self.generators):
            out[f"rng.agent{a}"] = g.get_state()
        return out

    def load_state_tensors(self, tensors: dict[str, torch.Tensor], weights_only: bool = False) -> None:
        """Inverse of state_tensors; weights_only keeps this PPO's fresh Adam state and generators."""
        model = {k[len("model."):]: v for k, v in tensors.items() if k.startswith("model.")}
        self.model.load_state_dict(model, strict=True)
        if weights_only:
            return
        for name, p in self.model.named_parameters():
            state = {key: tensors[f"adam.{name}.{key}"] for key in ("step", "exp_avg", "exp_avg_sq")
                     if f"adam.{name}.{key}" in tensors}
            if state:
                self.optimizer.state[p] = {k: v.clone() for k, v in state.items()}
        for a, g in enumerate(self.generators):
            g.set_state(tensors[f"rng.agent{a}"])
