"""The training environment is the ROS core: same plant, backup, reward and state, step for step."""

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from ewh_control.agent.registry import make_controller
from ewh_control.control.decision import Observation
from ewh_control.learning.env import EWHVecEnv, actor_input, critic_input
from ewh_control.learning.gym_env import EWHGymEnv
from ewh_control.learning.mdp import reward_kw, state
from ewh_control.learning.ppo import PPO, PPOConfig, p_on
from ewh_control.scoring.summary import meter_trace
from ewh_control.simulation.in_process import make_scenario, run_in_process
from ewh_sim.comfort import ComfortBand
from ewh_sim.forecast import house_forecast_features

BAND = ComfortBand()


@pytest.mark.parametrize("controller", ["hc", "rbc"])
def test_env_equals_in_process_simulation(controller):
    """Two houses in one env, each driven by the controller, match run_in_process bit for bit."""
    scenarios = [make_scenario(h, days=2, controller=controller) for h in ("house1", "house5")]
    runs = [run_in_process(s) for s in scenarios]
    env = EWHVecEnv([s.house for s in scenarios])
    ctrl = make_controller(controller)
    u_prev = np.zeros(2, dtype=int)
    f_e, f_p = zip(*(house_forecast_features(s.house) for s in scenarios))
    for k in range(len(scenarios[0].house)):
        x = env.state()
        for i, run in enumerate(runs):
            tr = run.trace
            mu = [tr.t_mean_c[max(k - j, 0)] for j in range(4)]
            expected = state(np.array([mu]), tr.t_backup_c[k], BAND.t_min_c, f_e[i][k], tr.pv_w[k],
                             f_p[i][k], env.quarter[i, k])
            np.testing.assert_array_equal(x[i], expected[0])
        proposals = [ctrl.act(Observation(env.stamp_s[i, k], env.tank.t_backup_c[i], env.tank.t_mean_c[i],
                                          env.pv_w[i, k], env.load_w[i, k], int(u_prev[i])))
                     for i in range(2)]
        out = env.step(np.array(proposals))
        for i, run in enumerate(runs):
            tr = run.trace
            assert out.u[i] == tr.u[k] and out.p_ewh_w[i] == tr.p_ewh_w[k]
            if k + 1 < len(tr):
                assert env.tank.t_bottom_c[i] == tr.t_bottom_c[k + 1]
            assert out.reward_kw[i] == reward_kw(tr.p_ewh_w[k], tr.load_w[k], tr.pv_w[k])
        u_prev = out.u
    assert out.episode_end.all()
    for i, run in enumerate(runs):
        assert run.trace.u.sum() > 0
        meter = meter_trace(run.trace, run.scenario.tariff, 900.0)
        assert meter.ewh_kwh == run.meter.ewh_kwh and meter.offtake_kwh == run.meter.offtake_kwh


def test_env_loops_the_year_and_keeps_the_tank():
    env = EWHVecEnv([make_scenario("training", days=1).house])
    for _ in range(96):
        out = env.step(np.ones(1))
    assert out.episode_end.all() and env.data_index == 0 and env.k == 96
    t_before = env.tank.t_mean_c.copy()
    assert env.state()[0, 9] == env.quarter[0, 0]
    np.testing.assert_array_equal(env.state()[0, 0], t_before)


def _random_actor_inputs(rng, n):
    """Eq. 16 rows with T_b spread over and beyond the band, hitting T_min and T_max exactly."""
    t_b = rng.uniform(30.0, 70.0, n)
    t_b[: n // 4] = BAND.t_min_c
    t_b[n // 4: n // 2] = BAND.t_max_c
    x = np.stack([t_b, t_b + rng.normal(0, 3, n), rng.uniform(0, 1.5, n), rng.uniform(0, 1, n),
                  rng.integers(0, 96, n)], axis=1)
    return torch.tensor(x, dtype=torch.float32)


@pytest.mark.parametrize("actor", ["expert", "fc"])
def test_backup_can_never_be_violated(actor):
    """Any policy (random agents, weights blown up to saturate the sigmoid) never beats Eq. 10.

    The expert actor's own output already obeys H; for both actors the applied u in the env does.
    """
    rng = np.random.default_rng(7)
    ppo = PPO(PPOConfig(actor=actor), BAND, seeds=list(range(6)))
    with torch.no_grad():
        for p in ppo.model.actor.parameters():
            p.mul_(torch.tensor([1.0, 30.0, 300.0, -300.0, 1e4, -1e4]).view(-1, *[1] * (p.dim() - 1)))
    x = _random_actor_inputs(rng, 4200).view(6, -1, 5)
    t_b = x[..., 0]
    u = ppo.act(x)
    log_prob, _ = ppo.evaluate(x, torch.zeros(6, x.shape[1], 9), u)
    assert torch.isfinite(log_prob).all()
    if actor == "expert":
        p1 = p_on(*ppo.model.actor(x))
        assert (p1[t_b <= BAND.t_min_c] == 1).all() and (p1[t_b >= BAND.t_max_c] == 0).all()
        assert (u[t_b <= BAND.t_min_c] == 1).all() and (u[t_b >= BAND.t_max_c] == 0).all()
        assert (ppo.act(x, greedy=True)[t_b >= BAND.t_max_c] == 0).all()
    # In the env: three days of states under these policies, applied u checked each step.
    env = EWHVecEnv([make_scenario("house2", days=3).house] * 6)
    violations = 0
    for _ in range(288):
        xs = env.state()
        t_b_env = xs[:, 4] + BAND.t_min_c
        u = ppo.act(torch.tensor(actor_input(xs, BAND), dtype=torch.float32).view(6, 1, 5))
        out = env.step(u.view(-1).numpy().astype(np.int8))
        violations += int(np.sum((t_b_env <= BAND.t_min_c) & (out.u != 1)))
        violations += int(np.sum((t_b_env >= BAND.t_max_c) & (out.u != 0)))
        assert critic_input(xs).shape == (6, 9)
    assert violations == 0


def test_gym_env_passes_the_checker_and_matches_the_vector_env():
    env = EWHGymEnv("house3", days=1)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    vec = EWHVecEnv([make_scenario("house3", days=1).house])
    for k in range(96):
        np.testing.assert_array_equal(obs, vec.state()[0].astype(np.float32))
        obs, reward, terminated, truncated, info = env.step(k % 2)
        out = vec.step(np.array([k % 2]))
        assert reward == out.reward_kw[0] and info["u"] == out.u[0] and not terminated
    assert truncated
