"""The launcher's nodes as processes (or in its own process): how each is started and stopped.

Each node runs as `python -m MODULE --ros-args ...` with the launcher's interpreter and
environment (the ROS wheels need both), in its own process group, so a Ctrl-C at the terminal
reaches the launcher only, which stops the nodes in its own order. Should the launcher die
without stopping them, they see it (msg_schemas.rosnode.LAUNCHER_PID_ENV) and stop.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

NODES = {  # node name -> (module whose main() runs it, its Node class)
    "plant": ("ewh_sim.plant_node", "PlantNode"),
    "playback": ("ewh_sim.playback_node", "PlaybackNode"),
    "agent": ("ewh_control.agent.node", "AgentNode"),
    "tariff_monitor": ("tariff_monitor.monitor_node", "TariffMonitorNode"),
}
RECORDER = ("ewh_control.recording.recorder_node", "RecorderNode")  # started when params has "recorder"
FOXGLOVE = ("ewh_control.foxglove.node", "FoxgloveNode")  # started with --foxglove PORT


def ros_args(params: dict, log_level: str, namespace: str = "/") -> list[str]:
    """A node's command line; `-p` values as the YAML rcl reads them, a string always quoted (an
    empty one is no value to rcl, and `1e3` or `true` would change type)."""
    out = ["--ros-args", "--log-level", log_level]
    if namespace != "/":
        out += ["-r", f"__ns:={namespace}"]
    for name, value in params.items():
        if isinstance(value, bool):
            text = str(value).lower()
        elif isinstance(value, str):
            text = "'" + value.replace("'", "''") + "'"
        else:
            text = repr(value) if isinstance(value, float) else str(value)
        out += ["-p", f"{name}:={text}"]
    return out


def start_in_process(params: dict, nodes: dict = NODES, namespace: str = "/") -> dict:
    """Build the nodes in this process (the log level is the process's, set at init)."""
    from importlib import import_module

    from rclpy.parameter import Parameter

    from msg_schemas.rosnode import startup_line

    started = {name: getattr(import_module(module), cls)(
                   parameter_overrides=[Parameter(k, value=v) for k, v in params[name].items()],
                   namespace=namespace)
               for name, (module, cls) in nodes.items()}
    for node in started.values():   # as a node process logs it (rosnode.run)
        node.get_logger().info(startup_line(node))
    return started


def start_processes(params: dict, log_level: str, nodes: dict = NODES,
                    namespace: str = "/") -> dict[str, subprocess.Popen]:
    """Start each node with this interpreter and environment (the ROS wheels need both)."""
    from msg_schemas.rosnode import LAUNCHER_PID_ENV

    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])  # the checkout (or site-packages) holding ewh_control
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    env[LAUNCHER_PID_ENV] = str(os.getpid())  # a node outliving this process stops by itself
    # Own process group: a Ctrl-C at the terminal reaches only the launcher, which stops the
    # nodes in order (the recorder last, so it has everything the others published). Should the
    # launcher die without stopping them, they see it (LAUNCHER_PID_ENV) and stop.
    return {name: subprocess.Popen([sys.executable, "-m", module, *ros_args(params[name], log_level, namespace)],
                                   env=env, stdin=subprocess.DEVNULL, process_group=0)
            for name, (module, _) in nodes.items()}


def stop_processes(children: dict[str, subprocess.Popen], grace_s: float | None = None) -> None:
    """SIGTERM every node; escalate only for one that hangs (`grace_s`, by default 10 s longer
    than a node waits for its subscribers' acknowledgements, rosnode.wait_for_acks).

    A node that is up stops cleanly on SIGTERM as on SIGINT (rosnode.stop_on_signals); one still
    importing, which holds nothing yet, ends at once and quietly (SIGTERM's default action),
    where SIGINT would print a KeyboardInterrupt traceback under the error that stopped the run.
    """
    from msg_schemas.rosnode import ACKED_S, RECORDER_ACKED_S

    grace_s = ACKED_S + RECORDER_ACKED_S + 10.0 if grace_s is None else grace_s
    for child in children.values():
        if child.poll() is None:
            child.send_signal(signal.SIGTERM)
    for name, child in children.items():
        try:
            child.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            print(f"warning: node {name} did not stop within {grace_s:g} s of SIGTERM, killing it",
                  file=sys.stderr)
            child.kill()
            child.wait()
