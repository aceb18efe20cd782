"""The ROS 2 loop: equivalence with the in-process run, start-up checks, and lost messages."""

import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ewh_control.scoring.summary import Trace, meter_trace
from ewh_control.simulation.in_process import make_scenario, run_in_process

ROOT = Path(__file__).resolve().parents[1]



@pytest.mark.parametrize("one_process, first_day, controller", [(True, 240.0, "ppo")])
def test_ros_loop_equals_in_process_run(ros_domain, ros_run, one_process, first_day, controller):
    """Same action every step, same temperatures and powers, same bill (two days). Every node in
    its own process: tests/test_namespaces.py (hc, namespaced, beside two more loops)."""
    scenario = make_scenario(days=2, first_day=first_day, controller=controller)
    trace, tariff_last, _ = ros_run(scenario, one_process, first_day=first_day)
    expected = run_in_process(scenario)
    for name in Trace.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(trace, name), getattr(expected.trace, name), err_msg=name)
    assert tariff_last["bill_eur"] == expected.meter.bill().total_eur
    assert tariff_last["mmp_kw"] == expected.meter.mmp_kw
    assert meter_trace(trace, scenario.tariff, 900.0).bill() == expected.meter.bill()
    assert trace.u.sum() > 0



@pytest.mark.parametrize("module, params, named", [
    ("ewh_control.agent.node", ["controller:=nope"], "controller"),
    ("ewh_control.agent.node", ["t_min_c:=60.0", "t_max_c:=50.0"], "t_min_c"),
    ("ewh_control.agent.node", ["controller:=rbc", "t_rbc_h:=25.0"], "t_rbc_h"),
    ("ewh_sim.plant_node", ["volume_l:=0.0"], "volume_l"),
    ("ewh_sim.plant_node", ["rated_power_w:=-2400"], "rated_power_w"),
    ("ewh_sim.plant_node", ["volume_l:=big"], "volume_l"),
    ("tariff_monitor.monitor_node", ["capacity_price_eur_per_kw_year:=-1.0"],
     "capacity_price_eur_per_kw_year"),
    ("ewh_sim.playback_node", ["house:=mansion"], "mansion"),
])
def test_impossible_parameters_stop_a_node_at_start_up(ros_domain, run_node, module, params, named):
    out = run_node(module, *params)
    assert out.returncode == 2, out.stderr
    assert named in out.stderr and "Traceback" not in out.stderr


def test_nodes_start_and_stop_cleanly_on_sigint(ros_domain):
    """SIGINT once the agent is up: its last subscription (household inputs) is in the graph."""
    import rclpy
    from rclpy.node import Node

    from msg_schemas.contract import HOUSEHOLD

    rclpy.init()
    probe = Node("probe")
    proc = subprocess.Popen([sys.executable, "-m", "ewh_control.agent.node"], cwd=ROOT,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60  # only a guard against a hang
        while probe.count_subscribers(HOUSEHOLD.topic) < 1:
            assert proc.poll() is None and time.monotonic() < deadline, "the agent did not come up"
            time.sleep(0.02)
        proc.send_signal(2)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        probe.destroy_node()
        rclpy.try_shutdown()
    assert proc.returncode == 0 and "Traceback" not in err


def test_lost_messages_never_deadlock_the_loop(ros_domain):
    """An agent whose commands are lost: the plant asks again, then lets the backup decide."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from ewh_sim.comfort import ComfortBand, backup_action
    from ewh_sim.plant_node import PlantNode
    from ewh_sim.playback_node import PlaybackNode
    from msg_schemas.contract import EWH_COMMAND, EWH_POWER, EWH_STATE
    from msg_schemas.convert import to_msg
    from msg_schemas.rosnode import record_publisher, record_subscription

    scenario = make_scenario(days=0.25)
    n = scenario.n_steps
    dropped, first_only = {3, 4}, {7}

    class LossyAgent(Node):
        """Answers like HC would, but its link loses the commands of some steps."""

        def __init__(self):
            super().__init__("lossy_agent")
            self.pub = record_publisher(self, EWH_COMMAND)
            self.sub = record_subscription(self, EWH_STATE, self.on_state)
            self.asked, self.u = {}, 0

        def on_state(self, v):
            k = round((v["stamp_s"] - scenario.house.start_s) / 900)
            self.asked[k] = self.asked.get(k, 0) + 1
            if k in dropped or (k in first_only and self.asked[k] == 1):
                return
            self.u = int(backup_action(v["t_backup_c"], self.u, ComfortBand()))
            self.pub.publish(to_msg(EWH_COMMAND, {"stamp_s": v["stamp_s"], "u": self.u,
                                                  "u_policy": self.u, "fallback": 0.0}))

    class PowerLog(Node):
        def __init__(self):
            super().__init__("power_log")
            self.powers = {}
            self.sub = record_subscription(self, EWH_POWER, lambda v: self.powers.setdefault(
                v["stamp_s"], v["p_ewh_w"]))

    rclpy.init()
    try:
        plant = PlantNode(parameter_overrides=[
            Parameter("start_s", value=scenario.house.start_s), Parameter("n_steps", value=n),
            Parameter("timeout_s", value=0.2), Parameter("max_retries", value=2)])
        nodes = [plant, PlaybackNode(parameter_overrides=[Parameter("days", value=1)]),
                 LossyAgent(), PowerLog()]
        executor = EventsExecutor()
        for node in nodes:
            executor.add_node(node)
        deadline = time.monotonic() + 60
        while len(nodes[3].powers) < n and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert len(nodes[3].powers) == n, f"{len(nodes[3].powers)}/{n} steps"
        # asked again, as configured: step 3 never answered (1 + max_retries asks), step 7 only
        # the second time (a third ask only if that answer took longer than timeout_s)
        assert nodes[2].asked[3] == 3 and nodes[2].asked[7] >= 2
        assert all(math.isfinite(p) for p in nodes[3].powers.values())
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()


def test_agent_node_takes_the_safe_action_on_a_nan_reading(ros_domain):
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node

    from ewh_control.agent.node import AgentNode
    from msg_schemas.contract import EWH_COMMAND, EWH_STATE, HOUSEHOLD
    from msg_schemas.convert import to_msg
    from msg_schemas.rosnode import record_publisher, record_subscription

    rclpy.init()
    try:
        agent, probe = AgentNode(), Node("probe")
        commands = []
        probe.sub = record_subscription(probe, EWH_COMMAND, commands.append)
        state_pub, household_pub = record_publisher(probe, EWH_STATE), record_publisher(probe, HOUSEHOLD)
        executor = EventsExecutor()
        executor.add_node(agent)
        executor.add_node(probe)
        readings = [(math.nan, 40.0), (math.inf, 60.0), (50.0, 50.0)]
        for i, (t_backup, t_mean) in enumerate(readings):
            stamp = 900.0 * i
            state_pub.publish(to_msg(EWH_STATE, {"stamp_s": stamp, "t_top_c": t_mean, "t_bottom_c": t_backup,
                                                 "t_backup_c": t_backup, "t_mean_c": t_mean}))
            household_pub.publish(to_msg(HOUSEHOLD, {"stamp_s": stamp, "pv_w": 0.0, "load_w": 0.0,
                                                     "draw_l": 0.0, "f_e": 0.0, "f_p_w": 0.0}))
        deadline = time.monotonic() + 20
        while len(commands) < 3 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        got = [(c["u"], c["fallback"]) for c in commands]
        # heat below T_min, off above T_max, then a valid reading: HC keeps the last command (off)
        assert got == [(1.0, 1.0), (0.0, 1.0), (0.0, 0.0)]
    finally:
        agent.destroy_node()
        probe.destroy_node()
        rclpy.try_shutdown()
