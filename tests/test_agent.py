"""The agent's decision core and its two clocks, without ROS (ewh_control.agent.core)."""

import logging
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ewh_control.agent import state_store
from ewh_control.agent.core import AgentCore, LockstepAgent, PeriodAgent
from ewh_control.agent.registry import make_controller
from ewh_sim.comfort import ComfortBand
from msg_schemas.wallclock import check_period

ROOT = Path(__file__).resolve().parents[1]
BAND = ComfortBand()   # 45 .. 55 C
LOG = logging.getLogger("test_agent")
STEP_S = 900.0


def state(stamp_s, t_c=50.0):
    return {"stamp_s": stamp_s, "t_top_c": t_c, "t_bottom_c": t_c, "t_backup_c": t_c, "t_mean_c": t_c}


def household(stamp_s, pv_w=0.0, load_w=300.0):
    return {"stamp_s": stamp_s, "pv_w": pv_w, "load_w": load_w, "draw_l": 0.0, "f_e": 1.0, "f_p_w": 4000.0}


def test_the_core_imports_no_rclpy():
    code = "import sys, ewh_control.agent.core; print('rclpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "False"


def test_lockstep_decides_each_stamp_once_when_state_and_inputs_are_in():
    agent = LockstepAgent(AgentCore(make_controller("hc"), BAND, LOG))
    assert agent.on_state(state(0.0, 44.0)) == []                 # inputs still missing
    [command] = agent.on_household(household(0.0))
    assert command == {"stamp_s": 0.0, "u": 1, "u_policy": 0, "fallback": 0.0}   # HC rests; Eq. 10 heats
    assert agent.on_state(state(0.0, 44.0)) == [command]          # the plant asks again: same answer
    assert agent.on_household(household(0.0)) == []              # a released stamp is not redone
    assert agent.on_household(household(STEP_S)) == []
    [command] = agent.on_state(state(STEP_S, 50.0))
    assert command["u"] == 1                                      # HC keeps heating inside the band
    assert agent.on_state(state(2 * STEP_S, 55.0)) == []
    [command] = agent.on_household(household(2 * STEP_S))
    assert (command["u"], command["u_policy"]) == (0, 1)          # T_max: Eq. 10 overrides HC


def test_an_implausible_reading_gets_the_safe_action_and_a_warning(caplog):
    agent = LockstepAgent(AgentCore(make_controller("hc"), BAND, LOG))
    agent.on_state(state(0.0, math.nan))
    with caplog.at_level(logging.WARNING, logger="test_agent"):
        [command] = agent.on_household(household(0.0))
    assert (command["u"], command["fallback"]) == (0, 1.0)
    assert "no valid temperature" in caplog.text


def test_state_file_every_nth_decision_and_a_restart_skips_the_decided_steps(tmp_path):
    path = tmp_path / "agent.state"
    core = AgentCore(make_controller("hc"), BAND, LOG, str(path), state_every_steps=2)
    agent = LockstepAgent(core)
    commands = []
    for k, t_c in enumerate((44.0, 50.0, 56.0)):
        agent.on_state(state(k * STEP_S, t_c))
        commands += agent.on_household(household(k * STEP_S))
    assert [c["u"] for c in commands] == [1, 1, 0]
    arrays, meta = state_store.load(path)                         # saved after decision 2, not 3
    assert int(arrays["u_prev"]) == 1 and meta["stamp_s"] == STEP_S and meta["command"] == commands[1]

    core.close()                                                  # the first agent is gone
    again = LockstepAgent(AgentCore(make_controller("hc"), BAND, LOG, str(path)))
    assert again.core.u_prev == 1
    assert again.on_state(state(STEP_S, 50.0)) == [commands[1]]   # re-sent: the saved command
    assert again.on_state(state(0.0, 50.0)) == [] and again.on_household(household(0.0)) == []
    again.on_state(state(2 * STEP_S, 50.0))
    [command] = again.on_household(household(2 * STEP_S))
    assert command["u"] == 1                                      # u_prev = 1 restored: HC heats on


def test_damaged_or_foreign_state_files(tmp_path, caplog):
    path = tmp_path / "agent.state"
    path.write_bytes(b"EWHSTATE1\n" + b"0" * 64 + b"\nPK broken")
    with pytest.raises(ValueError, match=r"parameter state_file: .*agent.state: checksum mismatch.*move the file away"):
        AgentCore(make_controller("hc"), BAND, LOG, str(path))
    state_store.save(path, {"u_prev": np.array(1, dtype=np.int8)}, {"controller": "hc", "command": {"u": 1}})
    with pytest.raises(ValueError, match="parameter state_file"):   # a command without its fields
        AgentCore(make_controller("hc"), BAND, LOG, str(path))
    state_store.save(path, {"u_prev": np.array(1, dtype=np.int8), "controller/w": np.zeros(3)},
                     {"controller": "ppo"})
    with caplog.at_level(logging.WARNING, logger="test_agent"):
        core = AgentCore(make_controller("hc"), BAND, LOG, str(path))
    assert core.u_prev == 1 and "only u_prev restored" in caplog.text
    with pytest.raises(ValueError, match="state_every_steps"):
        AgentCore(make_controller("hc"), BAND, LOG, state_every_steps=0)


@pytest.fixture(scope="module")
def learner_controller():
    """The shipped expert actor learning online (the ppo controller's own defaults)."""
    return lambda: make_controller("ppo", learn_online=True)


def test_a_learner_waits_for_the_last_steps_power_unless_asked_again(learner_controller):
    agent = LockstepAgent(AgentCore(learner_controller(), BAND, LOG))
    agent.on_state(state(0.0))
    [first] = agent.on_household(household(0.0))
    agent.on_household(household(STEP_S))
    assert agent.on_state(state(STEP_S)) == []                    # waits for step 0's P_EWH
    [second] = agent.on_power({"stamp_s": 0.0, "p_ewh_w": 2400.0 * first["u"]})
    assert second["stamp_s"] == STEP_S
    learner = agent.core.controller._learner
    assert learner.estimated_rewards == 0 and len(learner.builder.reward_kw) == 1

    agent.on_household(household(2 * STEP_S))
    assert agent.on_state(state(2 * STEP_S)) == []                # waits for step 1's power ...
    [third] = agent.on_state(state(2 * STEP_S))                   # ... until the plant asks again
    assert third["stamp_s"] == 2 * STEP_S and learner.estimated_rewards == 1


def test_a_learner_skips_a_step_the_plant_ran_without_it(learner_controller, caplog):
    agent = LockstepAgent(AgentCore(learner_controller(), BAND, LOG))
    agent.on_state(state(0.0))
    agent.on_household(household(0.0))
    agent.on_state(state(STEP_S))
    agent.on_household(household(STEP_S))                         # joined, awaiting step 0's power
    assert agent.on_state(state(2 * STEP_S)) == []                # step 1 ran without this agent
    with caplog.at_level(logging.WARNING, logger="test_agent"):
        assert agent.on_power({"stamp_s": 0.0, "p_ewh_w": 0.0}) == []
    assert f"stamp {STEP_S:.0f}: the plant ran this step without this agent" in caplog.text


def test_period_agent_decides_at_local_boundaries_on_fresh_records_only():
    tz = check_period(STEP_S, "Europe/Brussels")
    t0 = 1_790_000_200.0                                          # 100 s into a quarter hour
    agent = PeriodAgent(AgentCore(make_controller("hc"), BAND, LOG), STEP_S, 300.0, tz, t0)
    agent.on_record("state", state(t0, 44.0))
    agent.on_record("household", household(t0))
    assert agent.tick(t0 + 700.0) == []                           # no boundary yet
    boundary = t0 - 100.0 + STEP_S
    assert agent.tick(boundary - 1.0) == []
    [command] = agent.tick(boundary + 0.2)                        # records 900 s old: stale
    assert command["stamp_s"] == boundary and (command["u"], command["fallback"]) == (0, 1.0)
    agent.on_record("state", state(boundary + 800.0, 50.0))
    agent.on_record("heater", {"stamp_s": boundary + 800.0, "relay_on": 1.0, "p_ewh_w": 2400.0, "u": 1.0,
                               "mode": 0.0})
    assert agent.tick(boundary + 850.0) == []
    [command] = agent.tick(boundary + STEP_S)                     # fresh T_b, NaN household inputs
    assert (command["u"], command["fallback"]) == (1, 0.0)        # HC holds the bridge's relay state
    assert agent.tick(boundary + STEP_S + 1.0) == []
    with pytest.raises(ValueError, match="stale_s"):
        PeriodAgent(agent.core, STEP_S, 0.0, tz, t0)
