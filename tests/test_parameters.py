"""Parameters carry descriptors, and a change at run time is refused with the reason (what
`ros2 param set` on a running node sees), never accepted and silently ignored."""

import subprocess
import sys
import time

import rclpy
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, SetParameters
from rclpy.node import Node


def _call(node: Node, client, request):
    assert client.wait_for_service(timeout_sec=60.0), "the node's parameter service never appeared"
    future = client.call_async(request)
    rclpy.spin_until_future_complete(node, future, timeout_sec=60.0)
    assert future.done(), "no answer from the node's parameter service"
    return future.result()


def test_a_running_node_refuses_a_parameter_change_and_describes_its_parameters(ros_domain):
    agent = subprocess.Popen([sys.executable, "-m", "ewh_control.agent.node", "--ros-args",
                              "-p", "controller:=rbc", "-p", "t_rbc_h:=12.0"],
                             stderr=subprocess.PIPE, text=True)
    rclpy.init()
    probe = Node("param_probe")
    try:
        setter = probe.create_client(SetParameters, "/ewh_agent/set_parameters")
        value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=10.0)
        result = _call(probe, setter, SetParameters.Request(
            parameters=[Parameter(name="t_rbc_h", value=value)])).results[0]
        assert not result.successful and "read-only" in result.reason, result
        describer = probe.create_client(DescribeParameters, "/ewh_agent/describe_parameters")
        [descriptor] = _call(probe, describer, DescribeParameters.Request(names=["t_min_c"])).descriptors
        assert descriptor.read_only and "T_min" in descriptor.description, descriptor
        assert agent.poll() is None, "the agent must keep running after a refused change"
    finally:
        probe.destroy_node()
        rclpy.try_shutdown()
        agent.terminate()
        deadline = time.monotonic() + 30
        while agent.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        if agent.poll() is None:
            agent.kill()
        agent.wait()


def test_ranges_are_in_the_descriptors_and_a_value_outside_is_refused(ros_domain):
    """`ros2 param describe` shows a parameter's range; a start-up value outside it stops the
    node with a message naming the parameter (as the node's own checks do)."""
    import pytest
    from rclpy.parameter import Parameter

    from ewh_sim.plant_node import PlantNode
    from msg_schemas.rosnode import init, parameter_lines

    init(["test"])
    try:
        with pytest.raises(ValueError, match=r"parameter n_steps must be within 1\.\., got 0"):
            PlantNode(parameter_overrides=[Parameter("n_steps", value=0)])
        plant = PlantNode()
        [span] = plant.describe_parameter("max_retries").integer_range
        assert span.from_value == -1 and span.to_value == 2**63 - 1
        assert any(line.startswith("  n_steps (int, 96)") and "[range 1..]" in line
                   for line in parameter_lines(plant))
        plant.destroy_node()
    finally:
        rclpy.try_shutdown()
