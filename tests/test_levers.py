"""Issue #24's opt-in levers (PPOConfig.reward, critic_extra_state, comfort_lagrangian): cheap checks."""

from datetime import datetime
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from ewh_control.learning.env import EWHVecEnv, config_env, critic_input
from ewh_control.learning.mdp import EXTRA_FIELDS, marginal_bill_eur, month_calendar, reward_kw
from ewh_control.learning.online import OnlineLearner
from ewh_control.learning.ppo import PPO, PPOConfig
from ewh_control.learning.train import collect, lagrange_step
from ewh_sim.comfort import ComfortBand
from ewh_sim.household import HouseholdData

BAND = ComfortBand()
TZ = ZoneInfo("Europe/Brussels")
E_EUR_PER_KWH = 0.20 + 0.0524      # TariffParams: energy price + energy tax
C_EUR_PER_KW_MONTH = 47.78 / 12    # TariffParams: capacity price per year, Eq. 1 over 12 months


def _house(load_w, draw_l=None, start=datetime(2022, 1, 31, tzinfo=TZ)) -> HouseholdData:
    n = len(load_w)
    return HouseholdData("h", start.timestamp(), np.zeros(n), np.asarray(load_w, float),
                         np.zeros(n) if draw_l is None else np.asarray(draw_l, float))


def test_the_grid_weight_reaches_the_trainers_reward():
    """PPOConfig.reward_grid_weight is what config_env's steps are rewarded with (mdp.reward_kw)."""
    load = [300.0, 0.0]
    house = HouseholdData("h", datetime(2022, 6, 1, 12, tzinfo=TZ).timestamp(), np.array([1500.0, 0.0]),
                          np.asarray(load), np.zeros(2))
    rewards = {}
    for weight in (0.0, 0.7):
        env = config_env([house], PPOConfig(reward_grid_weight=weight), BAND)
        rewards[weight] = [float(env.step(np.array([1])).reward_kw[0]) for _ in load]
    # 2.4 kW: 1.2 kW on PV (1.5 - 0.3) and 1.2 kW from the grid, then a night's 2.4 kW
    assert rewards[0.0] == pytest.approx([1.2, 0.0], abs=1e-9)
    assert rewards[0.7] == pytest.approx([1.2 - 0.7 * 1.2, -0.7 * 2.4], abs=1e-9)
    assert rewards[0.7][0] == pytest.approx(float(reward_kw(2400.0, 300.0, 1500.0, grid_weight=0.7)))


def test_marginal_bill_by_hand_across_a_month_boundary():
    """Jan 31 23:00 -> Feb 1 00:15 local: a peak set in January is paid again in February."""
    load = np.zeros(192)
    load[[92, 93, 96]] = 3000.0  # 23:00, 23:15 on Jan 31 and 00:00 on Feb 1
    env = EWHVecEnv([_house(load)], reward="marginal_bill", t_init_c=52.0)
    u = np.zeros(192)
    u[[92, 93, 94, 96]] = 1
    got = {}
    for k in range(98):
        out = env.step(u[k:k + 1])
        assert out.p_ewh_w[0] == (2400.0 if u[k] else 0.0)  # the tank takes every command here
        got[k] = -out.reward_kw[0]
    energy = 2.4 * 0.25 * E_EUR_PER_KWH                       # one quarter at 2.4 kW from the grid
    first_peak = (5.4 - 2.5) * C_EUR_PER_KW_MONTH             # 3 kW load + 2.4 kW over the 2.5 kW floor
    assert got[92] == pytest.approx(energy + first_peak)
    assert got[93] == pytest.approx(energy)                    # the same peak again: no capacity fee
    assert got[94] == pytest.approx(energy)                    # 2.4 kW stays below the floor
    assert got[95] == 0.0
    assert got[96] == pytest.approx(energy + first_peak)       # February's first peak
    assert all(got[k] == 0.0 for k in range(92))
    assert env.month_peak_w[0] == 5400.0


def test_marginal_bill_counts_pv_as_free_and_lost_injection():
    # 3 kW PV, 1 kW load: the EWH's 2.4 kW run on the 2 kW surplus plus 0.4 kW from the grid
    bill = marginal_bill_eur(2400.0, 1000.0, 3000.0, 0.0)
    assert bill == pytest.approx(0.4 * 0.25 * E_EUR_PER_KWH)


def test_month_calendar_marks_months_and_the_share_left():
    start = datetime(2022, 2, 28, 23, 45, tzinfo=TZ).timestamp()
    month, left = month_calendar([start, start + 900.0])
    assert list(month) == [2022 * 12 + 1, 2022 * 12 + 2]
    assert left[0] == pytest.approx(900.0 / (28 * 86400.0))
    assert left[1] == 1.0


def test_extra_state_has_its_values_and_shapes():
    draw = np.zeros(192)
    draw[[0, 1, 100, 101, 102, 103]] = [10.0, 20.0, 5.0, 6.0, 7.0, 8.0]
    env = EWHVecEnv([_house(np.full(192, 1500.0), draw)] * 2, extra=True)
    x = env.state()
    assert x.shape == (2, 10 + len(EXTRA_FIELDS)) and critic_input(x, True).shape == (2, 14)
    assert critic_input(x).shape == (2, 9)
    assert x[0, 10] == pytest.approx(0.3)         # 1.5 kW net load / 5
    assert x[0, 11] == pytest.approx(0.5)         # no peak yet: the 2.5 kW floor / 5
    assert x[0, 12] == pytest.approx(1.0 / 31)    # Jan 31 00:00: one day of 31 left
    for k in range(95):
        env.step(np.ones(2))
    assert env.state()[0, 11] == pytest.approx((1500.0 + 2400.0) / 5000.0)  # January's peak: heating
    env.step(np.ones(2))
    x = env.state()  # step 96 = Feb 1, 00:00
    assert x[0, 12] == 1.0 and x[0, 11] == pytest.approx(0.5)  # a new month, no peak yet
    assert x[0, 14] == pytest.approx(30.0 / 100)  # yesterday 00:00..01:00 drew 10 + 20 L
    assert x[0, 13] == 0.0                        # steps 92..95 drew nothing
    for k in range(8):
        env.step(np.ones(2))
    x = env.state()  # step 104
    assert x[0, 13] == pytest.approx(26.0 / 100)  # steps 100..103
    assert EWHVecEnv([_house(np.full(192, 1500.0), draw)]).state().shape == (1, 10)  # the default


def test_lagrange_multiplier_rises_above_target_falls_below_and_is_clipped():
    cfg = PPOConfig(comfort_lagrangian=True, comfort_lambda_lr=0.1, comfort_lambda_max=1.0)
    lam = lagrange_step(np.array([0.5, 0.5, 0.0, 0.95]), np.array([0.02, 0.005, 0.0, 0.1]), 0.01, cfg)
    np.testing.assert_allclose(lam, [0.6, 0.45, 0.0, 1.0])


def test_the_cold_draw_penalty_is_subtracted_exactly_at_cold_draws():
    house = _house(np.zeros(96), np.full(96, 30.0))  # a draw every quarter, tank near T_min
    cfg = PPOConfig(rollout_steps=48, minibatches=1)
    rewards, traces = [], []
    for penalty in (None, np.array([0.7])):
        env = EWHVecEnv([house], t_init_c=46.0)
        rollout, _, trace = collect(PPO(cfg, BAND, [3]), env, 48, penalty)
        rewards.append(rollout.reward_kw.numpy().reshape(-1))
        traces.append(trace["cold_draw"].reshape(-1))
    np.testing.assert_array_equal(traces[0], traces[1])
    assert traces[0].sum() > 0
    np.testing.assert_allclose(rewards[0] - rewards[1], 0.7 * traces[0], atol=1e-6)


@pytest.mark.parametrize("lever", [{"reward": "marginal_bill"}, {"critic_extra_state": True},
                                   {"comfort_lagrangian": True}, {"comfort_floor_raise_c": 5.0}])
def test_online_learning_refuses_a_lever_it_cannot_observe(lever):
    cfg = PPOConfig(**lever)
    weights = {k: v for k, v in PPO(cfg, BAND, [0]).state_tensors().items() if k.startswith("model.")}
    with pytest.raises(ValueError, match="paper's MDP only"):
        OnlineLearner(cfg, BAND, weights, 1)


def test_the_defaults_are_the_papers_mdp():
    cfg = PPOConfig()
    assert (cfg.reward, cfg.critic_extra_state, cfg.comfort_lagrangian) == ("eq4", False, False)
    assert "critic_extra_state" not in cfg.architecture()
    with pytest.raises(ValueError, match="reward"):
        PPOConfig(reward="bill")
    assert cfg.reward_grid_weight == 0.0  # Eq. 4 as written
    for bad in ({"reward_grid_weight": -0.5}, {"reward_grid_weight": 11.0},
                {"reward_grid_weight": 1.0, "reward": "marginal_bill"}):
        with pytest.raises(ValueError, match="reward_grid_weight must be 0..10 and goes with reward eq4"):
            PPOConfig(**bad)
    assert cfg.floor.draw_days == 1     # the floor's forecast: the coming hour a day ago
    for days in (0, 29):
        with pytest.raises(ValueError, match=f"comfort_floor_draw_days must be 1..28, got {days}"):
            PPOConfig(comfort_floor_draw_days=days)
    assert (cfg.floor.day_ago, cfg.floor.draw_hours) == (False, 1)  # the coming hour, as the mean
    for hours in (0, 13):
        with pytest.raises(ValueError, match=f"comfort_floor_draw_hours must be 1..12, got {hours}"):
            PPOConfig(comfort_floor_draw_hours=hours)
    for preempt in ({"comfort_floor_preempt_c": 2.0},  # no floor, no peak trigger
                    {"comfort_floor_preempt_c": 8.0, "comfort_floor_raise_c": 7.0, "comfort_floor_peak_hours": 2}):
        with pytest.raises(ValueError, match="comfort_floor_preempt_c must be 0..comfort_floor_raise_c"):
            PPOConfig(**preempt)
    assert (cfg.floor.volume_margin_c, cfg.floor.peak_volume_margin_c) == (-1.0, -1.0)  # off: the raise
    for volume in ({"comfort_floor_volume_margin_c": 11.0},
                   {"comfort_floor_volume_margin_c": 1.0, "comfort_floor_adapt_step_c": 0.5}):
        with pytest.raises(ValueError, match="comfort_floor_volume_margin_c must be < 0 .off. or 0..10 K"):
            PPOConfig(**volume)
    for peak in ({"comfort_floor_peak_volume_margin_c": 1.0},   # no peak trigger
                 {"comfort_floor_peak_volume_margin_c": 11.0, "comfort_floor_peak_hours": 2}):
        with pytest.raises(ValueError, match="comfort_floor_peak_volume_margin_c must be < 0 .off. or 0..10 K"):
            PPOConfig(**peak)


@pytest.mark.parametrize("actor", ["expert", "fc"])
def test_an_actor_with_the_net_load_runs_alike_in_torch_numpy_and_the_controller(tmp_path, actor):
    import torch

    from ewh_control.control.decision import Observation
    from ewh_control.learning.checkpoint import load_policy
    from ewh_control.learning.numpy_policy import load_numpy_policy
    from ewh_control.learning.policy import PPOController
    from ewh_control.learning.ppo import p_on
    from ewh_control.learning.train import PRETRAINED, RunSpec, train

    cfg = PPOConfig(actor=actor, actor_net_load=True, pretrain_years=1, test_years=0.5, rollout_steps=48)
    train(cfg, RunSpec(run_dir=str(tmp_path), seeds=(0,), days=2), progress=False)
    path = tmp_path / PRETRAINED
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(44, 56, 64), rng.uniform(44, 56, 64), rng.uniform(0, 1.5, 64),
                         rng.uniform(0, 1.2, 64), rng.integers(0, 96, 64), rng.uniform(-1, 1, 64)])
    with torch.no_grad():
        expected = p_on(*load_policy(path).model.actor(torch.as_tensor(x, dtype=torch.float32)[None]))[0]
    policy = load_numpy_policy(path)
    np.testing.assert_allclose(policy.probabilities(x), expected.numpy(), atol=1e-6)
    controller = PPOController(checkpoint=str(path))
    stamp = datetime(2022, 3, 1, 12, tzinfo=TZ).timestamp()
    for load_w in (0.0, 2000.0, 5000.0):
        obs = Observation(stamp, 50.0, 50.0, 1000.0, load_w, 0, 0.8, 3000.0)
        p = policy.p_on(np.array([50.0, 50.0, 0.8, 1000.0 / 3000.0, 48, (load_w - 1000.0) / 5000.0]))
        assert controller.act(obs) == int(p >= 0.5)
