"""PPO's hyper-parameters and the actors' layout constants: no torch, so a checkpoint's header
and the numpy greedy policy (ewh_control.learning.numpy_policy) read them without loading torch."""

from __future__ import annotations

from dataclasses import dataclass

from ewh_control.control.comfort_floor import FloorParams

ACTOR_KINDS = ("expert", "fc")  # ewh_control.learning.ppo.ACTORS implements each
N_HOURS = 24  # expert actor: one sub-network per hour of the day (Sec. 2.3)
QUARTERS_PER_HOUR = 4
REWARDS = ("eq4", "marginal_bill")  # PPOConfig.reward: Eq. 4, or mdp.marginal_bill_eur (issue #24)


@dataclass(frozen=True)
class PPOConfig:
    """Every hyper-parameter of training; the paper fixes clip, gamma, lambda and the layer sizes."""

    # Experiment (Sec. 3.1): pre-training on the training year, then one year online per test house.
    pretrain_years: float = 15.0
    test_years: float = 1.0
    # Rollout: steps per environment between updates (5 days; divides a 365-day year, 73 updates).
    rollout_steps: int = 480
    envs_per_agent: int = 1           # the paper trains each agent on one house
    # PPO, Eq. 11-15.
    clip_eps: float = 0.2             # epsilon of Eq. 11 (paper)
    gamma: float = 0.99               # Eq. 14-15 (paper)
    gae_lambda: float = 0.99          # Eq. 14 (paper)
    update_epochs: int = 8            # passes over each rollout
    minibatches: int = 4              # per epoch: 120 samples each at the defaults
    learning_rate: float = 1e-3       # Adam, constant (the test phase keeps learning online);
    #                                   3 years of pre-training: bills 4.4 % below HC vs 0.8 % at 3e-4
    adam_eps: float = 1e-5            # CleanRL's value
    max_grad_norm: float = 0.5        # per agent, over actor and critic together
    value_coef: float = 0.5           # weight of the critic objective Eq. 12
    entropy_coef: float = 0.01        # small bonus that keeps the Bernoulli policy exploring
    normalize_advantages: bool = True  # per agent and minibatch, as CleanRL
    # Networks (Sec. 2.3, 3.1).
    actor: str = "expert"             # "expert" (24 hourly sub-networks) or "fc" (non-expert)
    critic_hidden: int = 28           # critic: 2 x 28 ReLU on Eq. 17 (paper)
    fc_actor_hidden: int = 10         # non-expert actor: 2 x 10 ReLU on Eq. 16 (paper)
    expert_feature_width: int = 8     # expert layer 1, shared by the hours: feature extraction (ours)
    expert_hidden_width: int = 8      # expert layer 2, shared (ours); layer 3, the logit, is hourly
    expert_blend_hours: bool = True   # blend the two nearest hours' logits linearly in time
    # Expert: pre-training trains one output layer for all hours (equal at init, gradients
    # averaged over the hours); from it every hour learns its own online (the test phase). Ours:
    # separate hourly layers from the start learn a time table that ignores PV (docs/learning.md).
    expert_pretrain_shared_head: bool = True
    # Issue #24 levers, all opt-in (the defaults are the paper's MDP: Eq. 4, 7, 16, 17 as written).
    # Reward: "eq4" (Eq. 4, fixed P^c) or "marginal_bill" (minus the step's marginal bill in EUR:
    # energy plus the capacity fee when the step raises the month's peak, mdp.marginal_bill_eur).
    reward: str = "eq4"
    # With "eq4": the EWH's power from the grid (P_EWH - P_sc) also costs this much per kW of the
    # reward, which Eq. 4 leaves free below P^c (mdp.reward_kw); 0 is the paper's Eq. 4.
    reward_grid_weight: float = 0.0
    # Critic input: Eq. 17 plus the net household load, the month's peak so far, the share of the
    # month left and recent draws (mdp.EXTRA_FIELDS); the actor keeps Eq. 16.
    critic_extra_state: bool = False
    # Actor input: Eq. 16 plus the step's net household load (P_D - P_PV) / 5 kW, which the agent
    # node observes (Observation.load_w, pv_w): the actor can then keep off its peaks.
    actor_net_load: bool = False
    # PPO-Lagrangian comfort (trainer only: it needs the outlet temperature at each draw): the
    # reward minus lambda per cold-draw step (a draw while the outlet is below T_min); after every
    # update lambda += comfort_lambda_lr x (rate / target - 1), clipped to [0, comfort_lambda_max],
    # rate = the rollout's cold-draw steps per step, target = comfort_target_ratio x HC's on the
    # training house. Online (test phase) lambda stays at its pre-trained value.
    comfort_lagrangian: bool = False
    comfort_target_ratio: float = 1.0   # < 1 leaves a margin for houses colder than training
    comfort_lambda_lr: float = 0.05     # per update, per unit of relative excess of the rate
    comfort_lambda_max: float = 5.0     # cap of lambda, in the reward's unit per cold-draw step
    # Comfort floor (0 = off; control.comfort_floor): heat while T_b < T_min + comfort_floor_raise_c
    # [K] if the coming hour drew >= comfort_floor_draw_l tap litres (their mean over the last
    # comfort_floor_draw_days days at that hour; 1: a day ago; with comfort_floor_day_ago also
    # when a day ago's hour alone drew that much), as estimated from the tank's heat
    # balance (the agent node runs it too), unless the step's net household load exceeds
    # comfort_floor_guard_kw; the backup H stays last. With comfort_floor_peak_hours > 0 it also
    # heats (below the same T_min + raise) ahead of the coming hours whose net load a day ago,
    # with the element on, would top the month's peak so far, where heating now does not.
    comfort_floor_raise_c: float = 0.0
    comfort_floor_draw_l: float = 20.0
    comfort_floor_guard_kw: float = float("inf")
    comfort_floor_peak_hours: int = 0
    comfort_floor_draw_days: int = 1
    comfort_floor_day_ago: bool = False
    comfort_floor_draw_hours: int = 1   # ... ahead of any of the coming hours that expects a draw
    # With the peak trigger: heat whenever T_b < T_min + comfort_floor_preempt_c [K] and heating
    # now does not top the month's peak so far, before the backup H heats at whatever load (0: off).
    comfort_floor_preempt_c: float = 0.0
    # Each house its own margin: the draw trigger's raise moves by dual ascent on the agent's cold
    # draws against those of HC's tank run on the same estimated draws (control.comfort_floor): +step
    # per own cold draw, -target x step per HC's, within [min, max] K, from comfort_floor_adapt_start_c
    # (< 0: comfort_floor_raise_c, which the peak trigger keeps); 0 keeps the raise fixed.
    comfort_floor_adapt_step_c: float = 0.0
    comfort_floor_adapt_target: float = 1.0
    comfort_floor_adapt_min_c: float = 0.0
    comfort_floor_adapt_max_c: float = 12.0
    comfort_floor_adapt_start_c: float = -1.0
    # The draw's size: with comfort_floor_volume_margin_c >= 0 [K] the draw trigger (in the hours
    # above) heats while the tank as read could not deliver the largest litres of the coming
    # comfort_floor_draw_hours hours on one of the last comfort_floor_draw_days days at T_min + this
    # margin, instead of holding T_min + comfort_floor_raise_c; with
    # comfort_floor_peak_volume_margin_c >= 0 [K] the peak trigger heats while those days' largest
    # litres of the coming peak hours would take T_b under T_min + this margin; < 0: off.
    comfort_floor_volume_margin_c: float = -1.0
    comfort_floor_peak_volume_margin_c: float = -1.0
    # Teacher (learning.teacher): before PPO's pre-training, this many epochs of behaviour cloning
    # of the actor on the perfect-foresight optimum's schedule of the training year; 0 = from scratch.
    teacher_epochs: int = 0

    @property
    def floor(self) -> FloorParams:
        """The comfort floor's parameters (control.comfort_floor.FloorParams)."""
        return FloorParams(self.comfort_floor_raise_c, self.comfort_floor_draw_l, self.comfort_floor_guard_kw,
                           self.comfort_floor_peak_hours, self.comfort_floor_draw_days,
                           self.comfort_floor_day_ago, self.comfort_floor_draw_hours,
                           self.comfort_floor_preempt_c, self.comfort_floor_adapt_step_c,
                           self.comfort_floor_adapt_target, self.comfort_floor_adapt_min_c,
                           self.comfort_floor_adapt_max_c, self.comfort_floor_adapt_start_c,
                           self.comfort_floor_volume_margin_c, self.comfort_floor_peak_volume_margin_c)

    def __post_init__(self) -> None:
        if self.actor not in ACTOR_KINDS:
            raise ValueError(f"actor must be one of {sorted(ACTOR_KINDS)}, got {self.actor!r}")
        for name in ("rollout_steps", "envs_per_agent", "update_epochs", "minibatches",
                     "critic_hidden", "fc_actor_hidden", "expert_feature_width",
                     "expert_hidden_width"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.reward not in REWARDS:
            raise ValueError(f"reward must be one of {list(REWARDS)}, got {self.reward!r}")
        if not (self.comfort_floor_raise_c >= 0 and self.comfort_floor_draw_l >= 0
                and self.comfort_floor_guard_kw > 0):
            raise ValueError("comfort_floor_raise_c and comfort_floor_draw_l must be >= 0, "
                             "comfort_floor_guard_kw > 0")
        if not 0 <= self.reward_grid_weight <= 10 or (self.reward_grid_weight and self.reward != "eq4"):
            raise ValueError(f"reward_grid_weight must be 0..10 and goes with reward eq4, got "
                             f"{self.reward_grid_weight} with reward {self.reward!r}")
        if self.teacher_epochs < 0:
            raise ValueError(f"teacher_epochs must be >= 0, got {self.teacher_epochs}")
        if not 1 <= self.comfort_floor_draw_days <= 28:
            raise ValueError(f"comfort_floor_draw_days must be 1..28, got {self.comfort_floor_draw_days}")
        if not 1 <= self.comfort_floor_draw_hours <= 12:
            raise ValueError(f"comfort_floor_draw_hours must be 1..12, got {self.comfort_floor_draw_hours}")
        if not 0 <= self.comfort_floor_preempt_c <= self.comfort_floor_raise_c or \
                (self.comfort_floor_preempt_c > 0 and self.comfort_floor_peak_hours == 0):
            raise ValueError(f"comfort_floor_preempt_c must be 0..comfort_floor_raise_c and needs "
                             f"comfort_floor_peak_hours > 0, got {self.comfort_floor_preempt_c}")
        if self.comfort_floor_adapt_step_c and not (
                0 < self.comfort_floor_adapt_step_c <= 5 and 0 < self.comfort_floor_adapt_target <= 10
                and 0 <= self.comfort_floor_adapt_min_c <= self.floor.draw_start_c <= self.comfort_floor_adapt_max_c
                <= 30):
            raise ValueError("comfort_floor_adapt_step_c must be 0..5 K with comfort_floor_adapt_target 0..10 and "
                             "0 <= comfort_floor_adapt_min_c <= its start <= comfort_floor_adapt_max_c "
                             f"<= 30 K, got {self.comfort_floor_adapt_step_c}, {self.comfort_floor_adapt_target}, "
                             f"{self.comfort_floor_adapt_min_c}, {self.floor.draw_start_c}, "
                             f"{self.comfort_floor_adapt_max_c}")
        if self.comfort_floor_volume_margin_c >= 0 and (self.comfort_floor_volume_margin_c > 10
                                                        or self.comfort_floor_adapt_step_c):
            raise ValueError("comfort_floor_volume_margin_c must be < 0 (off) or 0..10 K, and not with "
                             f"comfort_floor_adapt_step_c, got {self.comfort_floor_volume_margin_c}")
        if self.comfort_floor_peak_volume_margin_c >= 0 and (self.comfort_floor_peak_volume_margin_c > 10
                                                             or not self.comfort_floor_peak_hours):
            raise ValueError("comfort_floor_peak_volume_margin_c must be < 0 (off) or 0..10 K, with "
                             f"comfort_floor_peak_hours > 0, got {self.comfort_floor_peak_volume_margin_c}")
        if not 0 <= self.comfort_floor_peak_hours <= 23:
            raise ValueError(f"comfort_floor_peak_hours must be 0..23, got {self.comfort_floor_peak_hours}")
        for name in ("comfort_target_ratio", "comfort_lambda_lr", "comfort_lambda_max"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.rollout_steps * self.envs_per_agent < self.minibatches:
            raise ValueError("rollout_steps * envs_per_agent must be >= minibatches")

    def architecture(self) -> dict:
        """The fields that shape the weights: a checkpoint only loads into the same."""
        keys = ["actor", "critic_hidden"] + (["fc_actor_hidden"] if self.actor == "fc" else
                                             ["expert_feature_width", "expert_hidden_width",
                                              "expert_blend_hours"])
        keys += [k for k in ("critic_extra_state", "actor_net_load") if getattr(self, k)]  # old headers lack them
        return {k: getattr(self, k) for k in keys}


# The project's own learner (issue #24), the agent node's default: the paper's expert PPO with
# the levers that won the ablation (docs/learning.md, "Issue #24 levers"), each a departure from
# the paper's MDP: the net load in the actor (peaks), PPO-Lagrangian comfort in training, and the
# comfort floor with its peak guard, its peak trigger (2 h ahead), its draw forecast (the
# coming hour's mean over 7 days) and its heating ahead of the backup (within 1 K of T_min, where
# that tops no peak), which the agent node runs from its own readings; and in training, Eq. 4
# with the EWH's grid offtake priced at 1 per kW (reward_grid_weight).
SHIPPED_LEVERS = {"actor": "expert", "actor_net_load": True, "comfort_lagrangian": True,
                  "comfort_floor_raise_c": 7.0, "comfort_floor_guard_kw": 1.5, "comfort_floor_peak_hours": 2,
                  "comfort_floor_draw_days": 7, "comfort_floor_preempt_c": 1.0, "reward_grid_weight": 1.0}
