"""The teacher (learning.teacher): the optimum's commands along its own trajectory, and
behaviour cloning that makes the actors take them."""

import numpy as np
import pytest

from ewh_control.learning.config import PPOConfig
from ewh_control.learning.ppo import PPO
from ewh_control.learning.teacher import imitate, teacher_samples
from ewh_sim.comfort import ComfortBand
from ewh_sim.datasets import builtin_house

BAND = ComfortBand()


def test_the_samples_follow_the_optimums_schedule_through_the_plant(tmp_path):
    """u is the optimum's realised command (its trace), x the actor's inputs on that trajectory."""
    from ewh_control.planning.optimum import solve_cached

    house = builtin_house("training", days=2)
    cfg = PPOConfig(actor_net_load=True)
    x, u = teacher_samples(house, cfg, BAND, tmp_path)
    realised = solve_cached(house, tmp_path, band=BAND).trace
    np.testing.assert_array_equal(u, realised["u"])
    assert x.shape == (len(house), 6) and x.dtype == np.float32
    np.testing.assert_allclose(x[:, 0], realised["t_backup_c"], atol=1e-4)  # T_b at each step's start
    np.testing.assert_allclose(x[:, 5], (house.load_w - house.pv_w) / 5000.0, rtol=1e-6)


@pytest.mark.parametrize("actor", ["expert", "fc"])
def test_behaviour_cloning_makes_every_agent_take_the_teachers_command(actor):
    """A teacher that heats exactly when the net load is negative (PV surplus): before cloning the
    agents agree by chance, after it on nearly every free state."""
    rng = np.random.default_rng(0)
    n = 1000
    x = np.stack([rng.uniform(46, 54, n), rng.uniform(46, 54, n), rng.uniform(0, 1, n),
                  rng.uniform(0, 1, n), rng.integers(0, 96, n), rng.uniform(-1, 1, n)], 1).astype(np.float32)
    u = (x[:, 5] < 0).astype(np.float32)
    ppo = PPO(PPOConfig(actor=actor, actor_net_load=True), BAND, [0, 1, 2])
    ppo.share_hour_heads = actor == "expert"
    before = imitate(ppo, x, u, 0)
    after = imitate(ppo, x, u, 40, batch=128)
    assert before.max() < 0.8 and after.min() > 0.97, (before, after)
