<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ewh_control</name>
  <version>0.1.0</version>
  <description>
    Electric water heater control under the Flemish capacity tariff: a two-layer plant simulator,
    household data playback, the agent (backup hysteresis and learning controllers) and a tariff
    monitor, running in simulated or wall-clock time.
  </description>
  <maintainer email="maintainers@ewh-control.invalid">ewh_control maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- the installed launch file (launch/simulation.launch.py) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- scipy: the planner (MPC, optimum; its HiGHS LPs through the pip-only highspy) -->
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- the bridge uses paho-mqtt's 2.x API (CallbackAPIVersion.VERSION2): Debian 12's
       python3-paho-mqtt is 1.6, so on such a machine `pip install paho-mqtt==2.2.0` -->
  <exec_depend>python3-paho-mqtt</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <exec_depend>python3-pandas</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <!-- numba: the compiled tank step -->
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-gymnasium-pip</exec_depend>
  <!-- pip only (no rosdep key), pinned in requirements.txt:
       pip-only: safetensors mcap mcap-ros2-support pvlib demandlib pyarrow dsmr-parser tzdata highspy
       foxglove-sdk foxglove-websocket websockets ray
       (foxglove-sdk, foxglove-websocket and websockets: the optional live view; ray: the
       experiment grid's and the fleet's --executor ray; tests/test_package_xml.py checks this list against
       the code's imports); stable-baselines3 only for bench/ppo_vs_sb3.py. -->

  <test_depend>python3-pytest</test_depend>
  <!-- pip only: colcon-common-extensions (tests/test_colcon.py) -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
