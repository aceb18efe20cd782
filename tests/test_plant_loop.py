"""The plant's lockstep without ROS (ewh_sim.plant_loop): a live peer is waited for, a gone one is
found on the graph and handled as documented, and every step says who decided it."""

import numpy as np
import pytest

from ewh_control.agent.registry import make_controller
from ewh_control.control.decision import Observation, decide
from ewh_control.simulation.in_process import make_scenario, run_in_process
from ewh_sim.comfort import ComfortBand, backup_action
from ewh_sim.plant import Plant
from ewh_sim.plant_loop import Peers, PlantLoop
from msg_schemas.contract import CLOCK, EWH_COMMAND, EWH_POWER, EWH_STATE, HOUSEHOLD, DecidedBy

START_S = 1633039200.0
TIMEOUT_S = 1.0


def peers(household=1, command=1, power_subscribers=3, plants=1) -> Peers:
    pubs = {HOUSEHOLD.topic: household, EWH_COMMAND.topic: command,
            CLOCK.topic: plants, EWH_STATE.topic: plants, EWH_POWER.topic: plants}
    return Peers(pubs, power_subscribers)


def household(stamp_s, draw_l=10.0):
    return {"stamp_s": stamp_s, "pv_w": 0.0, "load_w": 500.0, "draw_l": draw_l, "f_e": 0.0, "f_p_w": 0.0}


def command(stamp_s, u):
    return {"stamp_s": stamp_s, "u": float(u), "u_policy": float(u), "fallback": 0.0}


def kinds(out):
    return [kind for kind, _ in out]


def of(out, kind):
    return [payload for k, payload in out if k == kind]


def started(n_steps=4, **kwargs):
    loop = PlantLoop(Plant(), ComfortBand(), START_S, n_steps, timeout_s=TIMEOUT_S, **kwargs)
    out = loop.on_tick(0.0, peers)
    assert kinds(out) == ["clock", "state"] and of(out, "clock") == [START_S]
    return loop


def test_the_loop_steps_exactly_as_the_in_process_run():
    """Driven with the data and HC's decisions, the loop's power records are the in-process run's."""
    scenario = make_scenario(days=1)
    expected = run_in_process(scenario).trace
    house, controller = scenario.house, make_controller("hc")
    loop = started(n_steps=len(house), min_power_subscribers=3)
    u_prev, now, powers = 0, 0.0, []
    for k in range(len(house)):
        stamp = house.stamp_s(k)
        state = loop.plant.readings(stamp)
        inputs = {"stamp_s": stamp, "pv_w": float(house.pv_w[k]), "load_w": float(house.load_w[k]),
                  "draw_l": float(house.draw_l[k]), "f_e": 0.0, "f_p_w": 0.0}
        u = decide(controller, Observation.from_records(state, inputs, u_prev), scenario.band).u
        now += 0.001
        assert loop.on_record("command", command(stamp, u), now) == []
        out = loop.on_record("household", inputs, now)
        powers += of(out, "power")
        u_prev = u
    assert loop.finished and len(powers) == len(house)
    for name in ("p_ewh_w", "t_outlet_c", "cutout", "u_applied", "decided_by"):
        np.testing.assert_array_equal([p[name] for p in powers], getattr(expected, name), err_msg=name)
    assert loop.decided == {DecidedBy.AGENT: len(house)}


def test_start_waits_for_every_peer_and_refuses_another_simulation():
    loop = PlantLoop(Plant(), ComfortBand(), START_S, 4, timeout_s=TIMEOUT_S, min_power_subscribers=3)
    assert loop.on_tick(0.0, lambda: peers(command=0)) == []
    assert loop.on_tick(0.1, lambda: peers(power_subscribers=2)) == []
    assert not loop.started
    (note,) = of(loop.on_tick(40.0, lambda: peers(power_subscribers=2)), "warning")
    assert "2 of" not in note and f"3 subscribers of {EWH_POWER.topic} (has 2)" in note
    out = loop.on_tick(40.1, lambda: peers(household=2))
    assert kinds(out) == ["error"] and loop.failure is not None
    assert "another simulation" in loop.failure and HOUSEHOLD.topic in loop.failure
    assert loop.on_tick(40.2, peers) == []     # a refused run stays refused


def test_a_slow_live_agent_is_waited_for_never_replaced():
    loop = started()
    loop.on_record("household", household(START_S), 0.1)
    waiting = [loop.on_tick(t, peers) for t in (1.0, 2.0, 29.9)]
    assert [kinds(o) for o in waiting] == [["info"], [], []]   # said once, then waits
    out = []
    for i in range(30, 600):                    # ten minutes of wall time, looked at every tick
        out += loop.on_tick(i, peers)
    assert of(out, "power") == [] and loop.failure is None and "alive" in waiting[0][0][1]
    # every LONG_WAIT_S without progress the step is published again, said and counted
    assert of(out, "clock") == [START_S] * 19 and len(of(out, "warning")) == 19
    assert "publishing the step again" in of(out, "warning")[0]
    out = loop.on_record("command", command(START_S, 1), 600.5)
    (power,) = of(out, "power")
    assert power["decided_by"] == DecidedBy.ASKED_AGAIN and power["u_applied"] == 1.0
    assert loop.waited_steps == 1 and loop.longest_wait_s == 600.5
    assert of(out, "clock") == [START_S + 900.0]


def test_a_gone_agent_is_replaced_by_the_backup_with_the_real_draw():
    loop = started()
    loop.on_record("household", household(START_S, draw_l=40.0), 0.1)
    assert loop.on_tick(0.5, lambda: peers(command=0)) == []   # not before timeout_s
    t_backup = loop.plant.readings(START_S)["t_backup_c"]
    reference = Plant()
    u = int(backup_action(t_backup, 0, ComfortBand()))
    expected = reference.step(START_S, u, 40.0)
    out = loop.on_tick(TIMEOUT_S, lambda: peers(command=0))
    (error,) = of(out, "error")
    assert "agent is gone" in error and "40.0 L" in error
    (power,) = of(out, "power")
    assert power["decided_by"] == DecidedBy.BACKUP and power["u_applied"] == u
    assert {k: power[k] for k in expected} == expected     # the draw was not dropped
    assert loop.decided[DecidedBy.BACKUP] == 1 and "backup" in loop.summary(1.0)


def test_a_gone_playback_stops_the_run_rather_than_drop_the_draw():
    loop = started()
    loop.on_record("command", command(START_S, 0), 0.1)
    out = loop.on_tick(TIMEOUT_S, lambda: peers(household=0))
    assert of(out, "power") == [] and loop.failure is not None
    assert "household playback is gone" in loop.failure and "draw" in loop.failure
    assert loop.on_record("household", household(START_S), 2.0) == []   # stopped for good


def test_a_plant_that_appears_while_this_one_steps_is_reported_and_this_run_goes_on():
    """The newcomer refuses (below); the run that was stepping first is never the one stopped."""
    loop = started()
    out = loop.on_tick(TIMEOUT_S, lambda: peers(plants=2))
    assert loop.failure is None and loop.running
    assert any("another plant" in text and "goes on" in text for text in of(out, "warning")), out
    assert loop.on_tick(2 * TIMEOUT_S, lambda: peers(plants=2)) == []   # said once
    out = loop.on_record("household", household(START_S), 2.5)
    out += loop.on_record("command", command(START_S, 1), 2.5)
    assert of(out, "clock") == [START_S + 900.0]                         # and it steps on


FIRST_TICK_NS = 1_000_000_000


def test_a_clock_tick_of_a_plant_that_was_stepping_first_refuses_or_stops_this_one():
    idle = PlantLoop(Plant(), ComfortBand(), START_S, 4, timeout_s=TIMEOUT_S)
    idle.on_clock(5, None)                               # a tick before this plant ever published
    assert "another simulation runs on" in idle.failure and "refusing to start" in idle.failure
    assert idle.on_tick(0.0, peers) == []                # refused for good: it never steps

    loop = started()
    assert loop.on_clock(FIRST_TICK_NS, FIRST_TICK_NS) == []        # its own first tick
    assert loop.on_clock(FIRST_TICK_NS + 7, FIRST_TICK_NS) == []    # a newcomer's, or its own
    assert loop.failure is None
    loop.on_clock(FIRST_TICK_NS - 1, FIRST_TICK_NS)                 # written before its first
    assert "was stepping first" in loop.failure and "this run stops" in loop.failure
    assert loop.on_record("household", household(START_S), 1.0) == []


def test_opt_in_retries_publish_the_step_again_then_the_backup_decides():
    loop = started(max_retries=2)
    loop.on_record("household", household(START_S), 0.1)
    out = loop.on_tick(1.0, peers) + loop.on_tick(2.0, peers)
    assert of(out, "clock") == [START_S, START_S] and len(of(out, "warning")) == 2
    out = loop.on_tick(3.0, peers)                         # the agent is alive but silent
    assert of(out, "power")[0]["decided_by"] == DecidedBy.BACKUP
    # the next step is answered after one more publication: decided by the agent, but counted
    stamp = START_S + 900.0
    loop.on_record("household", household(stamp), 3.1)
    loop.on_tick(4.0, peers)
    out = loop.on_record("command", command(stamp, 1), 4.1)
    assert of(out, "power")[0]["decided_by"] == DecidedBy.ASKED_AGAIN
    assert loop.decided == {DecidedBy.BACKUP: 1, DecidedBy.ASKED_AGAIN: 1}


def test_opt_in_retries_never_step_without_household_inputs():
    loop = started(max_retries=1)
    loop.on_record("command", command(START_S, 1), 0.1)
    loop.on_tick(1.0, peers)
    out = loop.on_tick(2.0, peers)
    assert of(out, "power") == [] and "no household inputs after 1" in loop.failure


@pytest.mark.parametrize("name, value", [("n_steps", 0), ("timeout_s", 0.0), ("max_retries", -2)])
def test_impossible_parameters_are_named(name, value):
    kwargs = {"n_steps": 4, "timeout_s": 1.0, "max_retries": -1, name: value}
    with pytest.raises(ValueError, match=name):
        PlantLoop(Plant(), ComfortBand(), START_S, **kwargs)
