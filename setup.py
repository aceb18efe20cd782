"""ament_python package `ewh_control`: one ROS package holding the four Python packages."""
from setuptools import find_packages, setup

PACKAGE = "ewh_control"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["ewh_control", "ewh_control.*", "ewh_sim", "tariff_monitor", "msg_schemas"]),
    package_data={"ewh_sim": ["data/*.npz", "data/*.csv"], "ewh_control.hardware": ["config/*.yaml"],
                  "ewh_control.learning": ["policies/*.safetensors"], "msg_schemas": ["fastdds.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", ["config/simulation.yaml", "config/real_heater.yaml"]),
        ("share/" + PACKAGE + "/launch", ["launch/simulation.launch.py"]),
    ],
    install_requires=["setuptools", "numpy"],
    zip_safe=True,
    maintainer="ewh_control maintainers",
    maintainer_email="maintainers@ewh-control.invalid",
    description="Electric water heater control under the Flemish capacity tariff (ROS 2).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "agent = ewh_control.agent.node:main",
            "plant = ewh_sim.plant_node:main",
            "playback = ewh_sim.playback_node:main",
            "tariff_monitor = tariff_monitor.monitor_node:main",
            "simulate = ewh_control.launch.single:main",
            "recorder = ewh_control.recording.recorder_node:main",
            "replay = ewh_control.launch.replay:main",
            "analyze = ewh_control.recording.analyze:main",
            "mqtt_bridge = ewh_control.hardware.mqtt_bridge:main",
            "virtual_heater = ewh_control.hardware.virtual_heater:main",
            "p1_reader = ewh_control.hardware.p1_reader:main",
            "foxglove = ewh_control.foxglove.node:main",
        ],
    },
)
