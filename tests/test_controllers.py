"""Backup controller (Eq. 10), hysteresis controller, and the safe action on bad readings."""

import math
import subprocess
import sys

import numpy as np
import pytest

from ewh_control.agent.registry import CONTROLLERS, controller_class, make_controller
from ewh_control.control.decision import Observation, decide
from ewh_control.control.rules import HysteresisController
from ewh_sim.comfort import ComfortBand, backup_action

BAND = ComfortBand()


def obs(t_backup_c, t_mean_c=None, u_prev=0):
    return Observation(stamp_s=0.0, t_backup_c=t_backup_c,
                       t_mean_c=t_backup_c if t_mean_c is None else t_mean_c,
                       pv_w=0.0, load_w=300.0, u_prev=u_prev)


@pytest.mark.parametrize("t, u, expected", [(44.0, 0, 1), (45.0, 0, 1), (45.01, 0, 0), (50.0, 1, 1),
                                            (54.99, 1, 1), (55.0, 1, 0), (70.0, 1, 0)])
def test_backup_controller_eq10(t, u, expected):
    assert backup_action(t, u, BAND) == expected


def test_backup_is_vectorised():
    np.testing.assert_array_equal(backup_action([40.0, 50.0, 60.0], [0, 1, 1], BAND), [1, 1, 0])


def test_hysteresis_heats_from_tmin_to_tmax_then_rests():
    hc = HysteresisController()
    u, trail = 0, []
    for t in [50, 47, 45, 48, 52, 55, 53, 46, 45]:
        u = decide(hc, obs(float(t), u_prev=u), BAND).u
        trail.append(u)
    assert trail == [0, 0, 1, 1, 1, 0, 0, 0, 1]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, -5.0, 130.0])
def test_bad_backup_reading_falls_back_to_safe_action(bad):
    cold = decide(HysteresisController(), obs(bad, t_mean_c=40.0, u_prev=0), BAND)
    assert cold.fallback and cold.u == 1                       # heat below T_min
    hot = decide(HysteresisController(), obs(bad, t_mean_c=58.0, u_prev=1), BAND)
    assert hot.fallback and hot.u == 0                         # never above T_max
    mid = decide(HysteresisController(), obs(bad, t_mean_c=50.0, u_prev=1), BAND)
    assert mid.fallback and mid.u == 0
    blind = decide(HysteresisController(), obs(bad, t_mean_c=math.nan, u_prev=1), BAND)
    assert blind.fallback and blind.u == 0 and "no valid temperature" in blind.reason


def test_controller_names_and_band_validation():
    assert make_controller("hc").name == "hc"
    with pytest.raises(ValueError, match="controller.*'nope'"):
        make_controller("nope")
    with pytest.raises(ValueError, match="t_min_c"):
        ComfortBand(t_min_c=55.0, t_max_c=55.0)
    with pytest.raises(ValueError, match="t_max_c"):
        ComfortBand(t_max_c=math.nan)


def at_local(text, u_prev=0):
    """An observation at a Brussels local time, mid-band so the backup does not interfere."""
    from datetime import datetime
    from zoneinfo import ZoneInfo
    stamp = datetime.fromisoformat(text).replace(tzinfo=ZoneInfo("Europe/Brussels")).timestamp()
    return Observation(stamp_s=stamp, t_backup_c=50.0, t_mean_c=50.0, pv_w=0.0, load_w=0.0,
                       u_prev=u_prev)


def test_rule_based_controller_heats_four_hours_from_t_rbc_local_time():
    rbc = make_controller("rbc", t_rbc_h=11.0)
    assert rbc.act(at_local("2022-01-10 10:45")) == 0
    assert rbc.act(at_local("2022-01-10 11:00")) == 1
    assert rbc.act(at_local("2022-07-10 14:45")) == 1          # summer time: still local 14:45
    assert rbc.act(at_local("2022-07-10 15:00")) == 0
    assert rbc.act(at_local("2022-07-10 15:00", u_prev=1)) == 1  # outside the window it is HC
    # the spring DST day (23 h): the window is in local time all the same
    assert rbc.act(at_local("2022-03-27 11:15")) == 1
    night = make_controller("rbc", t_rbc_h=22.0)
    assert night.act(at_local("2022-01-10 01:45")) == 1 and night.act(at_local("2022-01-10 02:00")) == 0


def test_rule_based_controller_stays_behind_the_backup():
    d = decide(make_controller("rbc", t_rbc_h=11.0), Observation(
        stamp_s=at_local("2022-01-10 12:00").stamp_s, t_backup_c=56.0, t_mean_c=56.0, pv_w=0.0,
        load_w=0.0, u_prev=1), BAND)
    assert d.u_policy == 1 and d.u == 0


@pytest.mark.parametrize("params, named", [({"t_rbc_h": 24.0}, "t_rbc_h"),
                                           ({"duration_h": 0.0}, "duration_h"),
                                           ({"timezone": "Mars/Olympus"}, "timezone")])
def test_rule_based_controller_refuses_bad_parameters(params, named):
    with pytest.raises(ValueError, match=named):
        make_controller("rbc", **params)


def test_ppo_controller_runs_the_shipped_expert_actor_behind_the_backup():
    ppo = make_controller("ppo")
    sunny = Observation(stamp_s=1656676800.0, t_backup_c=50.0, t_mean_c=50.0, pv_w=3000.0,
                        load_w=300.0, u_prev=0, f_e=1.2, f_p_w=4000.0)
    assert ppo.act(sunny) in (0, 1)
    assert decide(ppo, Observation(**{**sunny.__dict__, "t_backup_c": 44.0}), BAND).u == 1
    assert decide(ppo, Observation(**{**sunny.__dict__, "t_backup_c": 56.0}), BAND).u == 0


def test_a_nan_from_the_network_gives_the_safe_action():
    ppo = make_controller("ppo")
    for weight, bias in ppo._policy.layers:
        weight.fill(np.nan)
        bias.fill(np.nan)
    obs = Observation(stamp_s=1656676800.0, t_backup_c=50.0, t_mean_c=50.0, pv_w=0.0, load_w=0.0,
                      u_prev=1, f_e=0.5, f_p_w=1000.0)
    d = decide(ppo, obs, BAND)
    assert d.fallback and d.u == 0 and "policy failed" in d.reason


def test_ppo_controller_names_a_bad_checkpoint(tmp_path):
    with pytest.raises(ValueError, match="parameter checkpoint"):
        make_controller("ppo", checkpoint=str(tmp_path / "absent.safetensors"))
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="broken.safetensors"):
        make_controller("ppo", checkpoint=str(broken))


def test_a_thermostat_agent_imports_neither_torch_scipy_nor_the_planner():
    """The registry resolves names lazily: the agent node running hc loads only what hc needs."""
    probe = ("import sys; import ewh_control.agent.node; "
             "from ewh_control.agent.registry import make_controller; make_controller('hc'); "
             "heavy = ('torch', 'scipy', 'ewh_control.planning', 'ewh_control.learning'); "
             "print(sorted({m for m in sys.modules if m.startswith(heavy)}))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120,
                         check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_every_registered_name_resolves_to_its_controller():
    for name in CONTROLLERS:
        assert controller_class(name).name == name
