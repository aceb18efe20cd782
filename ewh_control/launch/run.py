"""The launcher's run on ROS: start the nodes, follow the steps over the wire, stop the nodes.

`run_ros` is the loop of ewh_control.launch.single.simulate: a collector node here takes every step's
records, so the summary is computed from what went over the wire; the progress bar, the look for
another simulation on the domain (foreign_publishers) and the wait for the recorder are here too.
How nodes are started and stopped is ewh_control.launch.nodes's.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from contextlib import nullcontext
from datetime import datetime
from zoneinfo import ZoneInfo

from ewh_control.launch.nodes import NODES, RECORDER, start_in_process, start_processes, stop_processes
from ewh_control.scoring.summary import Trace
from ewh_control.simulation.in_process import Scenario

LOOK_S = 0.05  # wall seconds between the run's looks at its nodes and progress
SETTLE_S = 0.5  # wall seconds between the last record and stopping the nodes
LOCAL_TZ = ZoneInfo("Europe/Brussels")  # the progress bar's simulated date


class RunInterrupted(Exception):
    """SIGINT/SIGTERM stopped the run: `trace` holds its leading steps that every topic had."""

    def __init__(self, trace: Trace, wall_s: float):
        super().__init__(f"interrupted after {len(trace)} steps")
        self.trace, self.wall_s = trace, wall_s


# Before starting its nodes the launcher looks for another simulation on its domain (see
# foreign_publishers): it waits until the ROS graph shows every participant this machine has on
# the domain, then EDP_SETTLE_S for their endpoints; DISCOVERY_GUARD_S bounds the wait for one
# that never answers (a stopped process), and DISCOVERY_S is the fixed wait where the machine's
# participants cannot be counted (not Linux) or discovery reaches beyond this machine.
DISCOVERY_S = 2.0
EDP_SETTLE_S = 0.5
DISCOVERY_GUARD_S = 15.0
DISCOVERY_NOTE_S = 3.0
RECORDER_NOTE_S = 10.0  # wall seconds of waiting for the recorder before saying so


def run_ros(scenario: Scenario, params: dict, one_process: bool, timeout: float, log_level: str,
            nodes: dict = NODES, stop=None, progress: bool = False, namespace: str = "/"):
    """Run the nodes until the collector has every step; (trace, last tariff record, wall s), or
    None after printing why not.

    `nodes` maps node names to (module, class); a recorder runs too when `params` has one, and
    the run ends only once it has recorded every step. `timeout` (wall s, None: none) guards
    against a hang; a live node is otherwise waited for. Once `stop` (a threading.Event) is set
    the nodes are stopped and RunInterrupted carries the steps that ran. `progress` shows a
    progress bar on stderr. Every node, the collector's too, runs in `namespace`.
    """
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions

    from ewh_control.launch.collector import Collector
    from msg_schemas.rosnode import init

    # signals are the caller's (`stop`): rclpy's own handler would raise inside its C++ code;
    # the level is every logger's from the start, so in-process nodes log at it while built too
    init([sys.argv[0], "--ros-args", "--log-level", log_level],
         signal_handler_options=SignalHandlerOptions.NO)
    executor = EventsExecutor()
    collector = Collector(scenario.house.start_s, scenario.house.step_s, scenario.n_steps,
                          namespace=namespace)
    executor.add_node(collector)
    if "recorder" in params:
        nodes = {"recorder": RECORDER, **nodes}
    started, children = {}, {}
    try:
        foreign = foreign_publishers(executor, collector)
        if foreign:
            print(f"error: another simulation runs on ROS_DOMAIN_ID {os.environ.get('ROS_DOMAIN_ID', 0)}"
                  f" in namespace {namespace} (publishers on {foreign}); give this run its own "
                  "--namespace or --domain-id", file=sys.stderr)
            return None
        if one_process:
            try:
                started = start_in_process(params, nodes, namespace)
            except (ValueError, OSError) as err:  # as a node process reports it, and exits 2
                print(f"error: {err}", file=sys.stderr)
                return None
            for node in started.values():
                executor.add_node(node)
        else:
            children = start_processes(params, log_level, nodes, namespace)
        deadline = None if timeout is None else time.monotonic() + timeout
        bar = progress_bar(scenario) if progress else nullcontext()
        next_look = 0.0
        with bar:
            while not collector.done:
                if stop is not None and stop.is_set():
                    collector.records.drain()
                    k = collector.leading_steps()
                    wall_s = time.time() - collector.first_wall if collector.first_wall else 0.0
                    recorder = started.get("recorder")
                    catch_up = time.monotonic() + RECORDER_NOTE_S  # an in-process recorder records
                    while (recorder is not None and not recorder.failure   # the steps that ran
                           and any(recorder.recorded(t) < k for t in recorder.steps)
                           and time.monotonic() < catch_up):
                        executor.spin_once(timeout_sec=0.05)
                    raise RunInterrupted(trace_head(collector.trace, k), wall_s)
                executor.spin_once(timeout_sec=0.1)
                now = time.monotonic()
                if now < next_look:  # one process: a step is many events; look at the rest less often
                    continue
                next_look = now + LOOK_S
                if progress:
                    show_progress(bar, scenario, collector.leading_steps())
                failed = {n: c.returncode for n, c in children.items() if c.poll() is not None
                          and not (n == "recorder" and c.returncode == 0)}  # it ends once all is in
                recorder = started.get("recorder")
                if "recorder" in failed or (recorder is not None and recorder.failure):
                    print("error: the recorder stopped: "
                          + (recorder.failure if recorder is not None else "see its error above")
                          + "; the run is stopped", file=sys.stderr)
                    return None
                plant = started.get("plant")
                if plant is not None and plant.loop.failure is not None:
                    failed["plant"] = plant.loop.failure
                if failed:
                    why = " (the plant stopped the run: its error above says why)" if "plant" in failed else ""
                    print(f"error: node(s) exited early: {failed}{why}", file=sys.stderr)
                    return None
                if deadline is not None and time.monotonic() > deadline:
                    print(f"error: run did not finish within {timeout:.0f} s: "
                          f"{collector.complete_steps}/{scenario.n_steps} steps recorded "
                          f"({collector.counts()})", file=sys.stderr)
                    return None
            if progress:  # the bar ends at the run's last step, not at its last look
                show_progress(bar, scenario, collector.leading_steps())
        # the monitor's last publish() may still be returning when its record has arrived here
        time.sleep(SETTLE_S)
        if not wait_for_recorder(executor, started.get("recorder"), children.get("recorder"), deadline):
            return None
        return collector.trace, collector.tariff_last, collector.wall_s
    finally:
        recorder = children.pop("recorder", None)
        stop_processes(children)
        if recorder:  # last, so it sees everything the others published
            stop_processes({"recorder": recorder})
        for node in [*started.values(), collector]:
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()


def progress_bar(scenario: Scenario):
    """A tqdm bar over the run's steps on stderr (redrawn in place on a terminal)."""
    from tqdm import tqdm

    tty = sys.stderr.isatty()
    return tqdm(total=scenario.n_steps, unit="step", desc="starting the nodes", file=sys.stderr,
                mininterval=0.2 if tty else 1.0, dynamic_ncols=tty, smoothing=0.1,
                bar_format="{desc}: {percentage:3.0f}%|{bar:20}| {n_fmt}/{total_fmt} steps"
                           "{postfix} [{elapsed}<{remaining}, {rate_fmt}]")


def show_progress(bar, scenario: Scenario, done: int) -> None:
    """Advance the bar to `done` steps; its postfix is the simulated local time reached.

    The clock (steps/s, time left) starts at the first step, not while the nodes start up.
    """
    if done > 0 and bar.desc == "starting the nodes":
        bar.reset()
        bar.set_description_str("simulating", refresh=False)
    if done > bar.n:
        when = datetime.fromtimestamp(scenario.house.stamp_s(done), LOCAL_TZ)
        bar.set_postfix_str(f"at {when:%Y-%m-%d %H:%M}", refresh=False)
        bar.update(done - bar.n)


def trace_head(trace: Trace, n: int) -> Trace:
    """The first n steps of a trace."""
    return Trace(**{name: getattr(trace, name)[:n] for name in Trace.__dataclass_fields__})


def foreign_publishers(executor, node) -> str:
    """Contract topics in `node`'s namespace that another simulation publishes on this domain;
    "" when there are none (a loop in another namespace does not count: its topics are others).

    Event-driven: it returns as soon as a contract publisher shows, or once the graph holds every
    DDS participant this machine has on the domain (counted from the UDP ports Fast DDS binds,
    msg_schemas.discovery) and their endpoints had EDP_SETTLE_S to arrive; at once on an empty
    domain. A participant that never answers is waited for DISCOVERY_GUARD_S, then the run goes
    on (its plant still refuses to start beside another simulation's).
    """
    from ewh_control.recording.bag import CONTRACT_TOPICS
    from msg_schemas.discovery import graph_participants, other_participants
    from msg_schemas.rosnode import resolved

    domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    local_only = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") == "LOCALHOST"
    start = time.monotonic()
    settled_at, noted, found = None, False, {}
    topics = [resolved(node, t) for t in CONTRACT_TOPICS]
    while True:
        executor.spin_once(timeout_sec=0.05)
        found = {t: infos for t in topics if (infos := node.get_publishers_info_by_topic(t))}
        now = time.monotonic()
        others = other_participants(domain)
        if found or now - start >= DISCOVERY_GUARD_S:
            if not found and others:
                print(f"note: {others - len(graph_participants(node))} process(es) on ROS_DOMAIN_ID "
                      f"{domain} did not answer DDS discovery within {DISCOVERY_GUARD_S:.0f} s; "
                      "starting anyway", file=sys.stderr)
            break
        if others is None or not local_only:
            if now - start >= DISCOVERY_S:
                break
            continue
        if others == 0:
            break
        if len(graph_participants(node)) >= others:
            settled_at = settled_at or now
            if now - settled_at >= EDP_SETTLE_S:
                break
        else:
            settled_at = None
        if not noted and now - start >= DISCOVERY_NOTE_S:
            noted = True
            print(f"waiting for DDS discovery of the {others} other process(es) on ROS_DOMAIN_ID "
                  f"{domain} (another simulation there is refused)", file=sys.stderr)
    named = {t: sorted({i.node_name for i in infos} - {"_NODE_NAME_UNKNOWN_"}) for t, infos in found.items()}
    return ", ".join(t + (f" by {', '.join(names)}" if names else "") for t, names in named.items())


def wait_for_recorder(executor, node, child: subprocess.Popen | None, deadline: float | None) -> bool:
    """Wait while the recorder (in-process `node` or process `child`) is alive and recording the
    rest; False (and why) if it exits with an error or the run's `deadline` passes."""
    if node is None and child is None:
        return True
    note_at = time.monotonic() + RECORDER_NOTE_S
    while not ((node.complete or node.failure) if node is not None else child.poll() is not None):
        if deadline is not None and time.monotonic() > deadline:
            print("error: the recorder had not recorded every step by the run's --timeout",
                  file=sys.stderr)
            return False
        if note_at is not None and time.monotonic() > note_at:
            note_at = None
            print("waiting for the recorder to record every step (it is alive, only behind)",
                  file=sys.stderr)
        if node is not None:
            executor.spin_once(timeout_sec=0.05)
        else:
            time.sleep(0.05)
    # the same words as a recorder that stops mid-run: a fast run may end before it fails
    if node is not None and node.failure:
        print(f"error: the recorder stopped: {node.failure}; the run is stopped", file=sys.stderr)
        return False
    if child is not None and child.returncode != 0:
        print(f"error: the recorder stopped: exit status {child.returncode} (its error above says "
              "why); the run is stopped", file=sys.stderr)
        return False
    return True
