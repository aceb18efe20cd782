"""The teacher (learning.teacher): the optimum's commands along its own trajectory, and
behaviour cloning that makes the actors take them."""

import re

import numpy as np
import pytest

from ewh_control.learning.config import PPOConfig
from ewh_control.learning.ppo import PPO
from ewh_control.learning.teacher import imitate, read_schedule, teacher_samples
from ewh_sim.comfort import ComfortBand
from ewh_sim.datasets import builtin_house

BAND = ComfortBand()


def test_the_samples_follow_the_optimums_schedule_through_the_plant(tmp_path):
    """u is the optimum's realised command (its trace), x the actor's inputs on that trajectory;
    the schedule read back from the optimum CLI's schedule.csv is the one it solved."""
    from ewh_control.planning.optimum import solve_cached, write_outputs

    house = builtin_house("training", days=2)
    cfg = PPOConfig(actor_net_load=True)
    result = solve_cached(house, None, band=BAND)
    write_outputs(tmp_path, result, house)
    schedule = read_schedule(tmp_path / house.name / "schedule.csv", house)
    np.testing.assert_array_equal(schedule, result.u)
    x, u = teacher_samples(house, cfg, BAND, schedule)
    realised = result.trace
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


@pytest.mark.parametrize("text, says", [
    ("t,u\n", "header must be 'stamp_s,u'"),
    ("stamp_s,u\n1,0\n", "1 rows, h has 3 steps"),
    ("stamp_s,u\n0,0\n900,2\n1800,1\n", "row 3: expected '900,0' or '900,1'"),
    ("stamp_s,u\n0,0\n900,1\n1700,1\n", "row 4: expected '1800,0'"),
])
def test_a_bad_schedule_file_is_named_with_its_row(tmp_path, text, says):
    from ewh_sim.household import HouseholdData

    house = HouseholdData("h", 0.0, np.zeros(3), np.zeros(3), np.zeros(3))
    path = tmp_path / "schedule.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=re.escape(f"teacher schedule {path}") + ".*" + re.escape(says)):
        read_schedule(path, house)
    with pytest.raises(ValueError, match="No such file"):
        read_schedule(tmp_path / "missing.csv", house)


def test_the_trainer_refuses_a_teacher_without_its_schedule(tmp_path, capsys):
    from ewh_control.learning.train import main

    assert main(["--run-dir", str(tmp_path / "r"), "--teacher-epochs", "3", "--days", "2"]) == 2
    assert "teacher_epochs needs the optimum's schedule" in capsys.readouterr().err
