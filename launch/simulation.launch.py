"""ROS 2 launch file of the closed-loop simulation, for machines with `ros2 launch` (see docs/ros.md).

    ros2 launch ewh_control simulation.launch.py days:=7 controller:=hc
    ros2 launch ewh_control simulation.launch.py params_file:=/path/to/my_simulation.yaml
    ros2 launch ewh_control simulation.launch.py namespace:=heater2   # beside other heaters

Starts the launcher's four nodes (plant, playback, agent, tariff monitor) with the parameters the
launcher (`ros2 run ewh_control simulate`) would give them: its own functions compute them from
the arguments below, which are its options (left empty, they take the launcher's default or the
parameter file's value). The parameter file (default: the installed config/simulation.yaml) goes
to every node, under those parameters, as with `simulate --params-file`.

`namespace` puts the four nodes, their topics and their clock under that ROS namespace, so
several of these launches (one per namespace) share one ROS graph without sharing a topic.

No summary here (that is the launcher's collector): the tariff monitor publishes the bill on
/tariff/summary, and `ros2 bag record -s mcap -a` records the run.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

PACKAGE = "ewh_control"
PARAMS_FILE = ("config", "simulation.yaml")   # under the package's share folder
# launch argument -> the launcher option it sets
ARGUMENTS = {"days": "--days", "first_day": "--first-day", "house": "--house", "seed": "--seed",
             "controller": "--controller", "step_timeout": "--step-timeout", "namespace": "--namespace"}
# launcher node -> (executable, ROS node name)
NODES = {"plant": ("plant", "ewh_plant"), "playback": ("playback", "household_playback"),
         "agent": ("agent", "ewh_agent"), "tariff_monitor": ("tariff_monitor", "tariff_monitor")}


def launch_nodes(context):
    from ewh_control.agent.registry import controller_class
    from ewh_control.launch import params_file
    from ewh_control.launch import single as launcher
    from ewh_control.simulation.in_process import make_scenario

    argv = ["--no-record"]
    for name, option in ARGUMENTS.items():
        value = LaunchConfiguration(name).perform(context)
        if value:
            argv += [option, value]
    for pair in LaunchConfiguration("param").perform(context).split():
        argv += ["--param", pair]
    file = (LaunchConfiguration("params_file").perform(context)
            or os.path.join(get_package_share_directory(PACKAGE), *PARAMS_FILE))
    file_params = params_file.launcher_params(file)
    args = launcher.parse_args(argv, params_file.launcher_defaults(file_params))
    controller_params = {**params_file.fields_of(controller_class(args.controller), file_params["agent"]),
                         **launcher.typed_controller_params(args.controller, args.param)}
    scenario = make_scenario(args.house, days=args.days, first_day=args.first_day, seed=args.seed,
                             controller=args.controller, controller_params=controller_params,
                             **params_file.scenario_overrides(file_params))
    params = launcher.node_parameters(scenario, args)
    params["plant"]["min_power_subscribers"] -= 1   # no launcher collector listens here
    return [Node(package=PACKAGE, executable=executable, name=name, namespace=args.namespace,
                 output="screen", parameters=[file, params[key]])
            for key, (executable, name) in NODES.items()]


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value="", description=f"the launcher's {option}")
         for name, option in ARGUMENTS.items()]
        + [DeclareLaunchArgument("param", default_value="",
                                 description="controller parameters NAME=VALUE, separated by spaces"),
           DeclareLaunchArgument("params_file", default_value="",
                                 description="ROS 2 parameter file (default: config/simulation.yaml)"),
           OpaqueFunction(function=launch_nodes)])
