"""Several heaters in one ROS graph: loops in their own namespaces never see each other's topics.

The contract's names are relative, so a namespace holds a whole loop, its clock included; these
tests run loops side by side on ONE domain and check that each one's result is the loop alone.
"""

import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ewh_control.scoring.summary import Trace, summarize
from ewh_control.simulation.in_process import make_scenario, run_in_process
from msg_schemas.contract import CLOCK, EWH_COMMAND, EWH_STATE, HOUSEHOLD, resolve

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
RUN_KEYS = {"steps_per_s", "wall_s", "mode", "interrupted", "steps_planned", "namespace",
            "tariff_monitor", "recording"}   # how the run went, not what it computed


def alone(controller: str):
    """(scenario, RunResult) of the loop run alone, in this process."""
    scenario = make_scenario(days=1, controller=controller)
    return scenario, run_in_process(scenario)


def recorded_trace(log, start_s: float, step_s: float, n: int) -> Trace:
    """The per-step trace a recording holds (its RunLog), as the collector fills it."""
    trace = Trace.empty(n)
    for steps in log.steps.values():
        for stamp, values in steps.items():
            trace.set_step(round((stamp - start_s) / step_s), values)
    return trace


def test_namespaced_loops_side_by_side_are_each_the_loop_alone(ros_domain, tmp_path):
    """At once on one domain: `simulate --loops 2` (rbc, each loop in one process) and
    `simulate --namespace heater3` (hc, every node its own process). Each loop is the in-process
    run of its own scenario, every field of every step (read back from its recording, which holds
    its own namespace's topics only), and its summary is that run's to the last bit."""
    from ewh_control.recording.analyze import analyze
    from ewh_control.recording.bag_reader import channels_found

    common = [sys.executable, "-m", "ewh_control.launch.single", "--days", "1", "--no-progress",
              "--runs-dir", str(tmp_path / "runs"), "--domain-id", str(ros_domain)]
    procs = [subprocess.Popen([*common, "--loops", "2", "--controller", "rbc", "--one-process",
                               "--json", str(tmp_path / "a.json")],
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True),
             subprocess.Popen([*common, "--namespace", "heater3", "--controller", "hc",
                               "--json", str(tmp_path / "b.json")],
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert "[/heater1] tariff monitor agrees" in outs[0] and "[/heater2] recording complete" in outs[0]
    summaries = {**json.loads((tmp_path / "a.json").read_text()),
                 "/heater3": json.loads((tmp_path / "b.json").read_text())}
    assert list(summaries) == ["/heater1", "/heater2", "/heater3"]
    expected = {c: alone(c) for c in ("rbc", "hc")}
    for ns, controller in (("/heater1", "rbc"), ("/heater2", "rbc"), ("/heater3", "hc")):
        scenario, run = expected[controller]
        house = scenario.house
        summary = summaries[ns]
        assert summary["namespace"] == ns
        assert {k: v for k, v in summary.items() if k not in RUN_KEYS} == json.loads(json.dumps(
            summarize(run.trace, run.meter, scenario.band, house.step_s))), ns
        mcap = Path(summary["recording"])
        assert ns.strip("/") in mcap.parent.name
        assert set(channels_found(mcap)) == {resolve(t, ns) for t in (
            CLOCK.topic, "household/inputs", "ewh/state", "ewh/command", "ewh/power", "tariff/summary")}
        analyzed, warnings, log = analyze(mcap)            # the namespace found in the file
        assert warnings == [] and analyzed["bill_eur"] == summary["bill_eur"]
        trace = recorded_trace(log, house.start_s, house.step_s, len(house))
        for name in Trace.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(trace, name), getattr(run.trace, name), err_msg=f"{ns} {name}")
    assert expected["hc"][1].meter.bill() != expected["rbc"][1].meter.bill()   # cross-talk would show


def wall_agent_params(state_file: Path) -> list:
    from rclpy.parameter import Parameter

    return [Parameter("clock_mode", value="wall"), Parameter("period_s", value=0.5),
            Parameter("stale_s", value=0.4), Parameter("state_file", value=str(state_file))]


def test_wall_clock_agents_in_two_namespaces_act_each_on_its_own_heater(ros_domain, tmp_path):
    """Two real-heater agents (wall clock) in /heater1 and /heater2 on one domain: heater1's tank
    is cold (44 C: Eq. 10 heats), heater2's hot (60 C: off). Each agent commands what its own
    readings call for, every period, as an agent alone does; neither sees the other's topics."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node

    from ewh_control.agent.node import AgentNode
    from msg_schemas.convert import to_msg
    from msg_schemas.hardware import live
    from msg_schemas.rosnode import init, record_publisher, record_subscription

    heaters = {"/heater1": 44.0, "/heater2": 60.0}
    init(["test"])
    try:
        probe = Node("probe")
        agents = {ns: AgentNode(namespace=ns, parameter_overrides=wall_agent_params(tmp_path / f"{k}.state"))
                  for k, ns in enumerate(heaters)}
        commands = {ns: [] for ns in heaters}
        state_pubs, probe.subs = {}, []
        for ns in heaters:   # the probe speaks to each heater by full name
            in_ns = lambda record: dataclasses.replace(live(record), topic=resolve(record.topic, ns))  # noqa: E731
            state_pubs[ns] = record_publisher(probe, in_ns(EWH_STATE))
            probe.subs.append(record_subscription(probe, in_ns(EWH_COMMAND), commands[ns].append))
        executor = EventsExecutor()
        for node in (probe, *agents.values()):
            executor.add_node(node)
        deadline, next_publish = time.monotonic() + 60, 0.0   # only a guard against a hang
        while min(sum(c["fallback"] == 0.0 for c in cs) for cs in commands.values()) < 3:
            assert time.monotonic() < deadline, {ns: len(cs) for ns, cs in commands.items()}
            executor.spin_once(timeout_sec=0.01)
            if time.monotonic() >= next_publish:
                next_publish = time.monotonic() + 0.05
                for ns, t_c in heaters.items():
                    state_pubs[ns].publish(to_msg(live(EWH_STATE), {
                        "stamp_s": time.time(), "t_top_c": t_c, "t_bottom_c": t_c, "t_backup_c": t_c,
                        "t_mean_c": t_c}))
        for ns, u in (("/heater1", 1.0), ("/heater2", 0.0)):
            fresh = [c for c in commands[ns] if c["fallback"] == 0.0]
            assert [c["u"] for c in fresh] == [u] * len(fresh), (ns, commands[ns])
            assert probe.count_publishers(resolve(EWH_COMMAND.topic, ns)) == 1      # its agent only
            assert probe.count_subscribers(resolve(EWH_STATE.topic, ns)) == 1       # its agent only
        assert probe.count_publishers(resolve(EWH_COMMAND.topic)) == 0              # nothing global
        for node in agents.values():
            node.destroy_node()
        probe.destroy_node()
    finally:
        rclpy.try_shutdown()


def test_use_sim_time_follows_the_clock_of_the_nodes_namespace(ros_domain):
    """rclpy's time source subscribes to the absolute /clock; `rosnode.init` remaps it to the
    namespace's clock, so a node with use_sim_time in /heater1 runs on heater1's simulated time."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    from msg_schemas.convert import clock_msg, qos_profile
    from msg_schemas.rosnode import init

    times = {"/heater1": 1_000.0, "/heater2": 2_000.0}
    init(["test"])
    try:
        probe = Node("probe")
        pubs = {ns: probe.create_publisher(Clock, resolve(CLOCK.topic, ns), qos_profile(CLOCK.qos)) for ns in times}
        observers = {ns: Node("observer", namespace=ns, parameter_overrides=[Parameter("use_sim_time", value=True)])
                     for ns in times}
        executor = EventsExecutor()
        for node in (probe, *observers.values()):
            executor.add_node(node)
        deadline = time.monotonic() + 30   # only a guard against a hang
        now = lambda: {ns: n.get_clock().now().nanoseconds / 1e9 for ns, n in observers.items()}  # noqa: E731
        while 0.0 in now().values():
            assert time.monotonic() < deadline, now()
            for ns, t_s in times.items():
                pubs[ns].publish(clock_msg(t_s))
            executor.spin_once(timeout_sec=0.05)
        assert now() == times
        for node in (probe, *observers.values()):
            node.destroy_node()
    finally:
        rclpy.try_shutdown()


def test_a_recording_of_two_loops_is_read_one_namespace_at_a_time(tmp_path):
    """analyze/replay read one loop: the file's only namespace, or the one asked for; a file of
    several loops without a choice is refused, naming them."""
    from rclpy.serialization import serialize_message

    from ewh_control.launch.replay import household_inputs
    from ewh_control.recording.bag import McapRecorder, RecordingError, contract_qos_dict
    from ewh_control.recording.bag_reader import read_log, recorded_steps
    from msg_schemas.convert import to_msg

    path = tmp_path / "two_0.mcap"
    rec = McapRecorder(path)
    loads = {"/heater1": 100.0, "/heater2/site_b": 200.0}
    for ns in loads:
        rec.declare(resolve(HOUSEHOLD.topic, ns), HOUSEHOLD.msg_type, [contract_qos_dict(HOUSEHOLD.qos)])
    for k in range(4):
        for ns, load_w in loads.items():
            rec.add(resolve(HOUSEHOLD.topic, ns), serialize_message(to_msg(HOUSEHOLD, {
                "stamp_s": 1.6e9 + 900.0 * k, "pv_w": 0.0, "load_w": load_w + k, "draw_l": 0.0,
                "f_e": 0.0, "f_p_w": 0.0})), 2 * k)
    rec.close()
    with pytest.raises(RecordingError, match="namespaces /heater1, /heater2/site_b; choose one"):
        read_log(path)
    with pytest.raises(RecordingError, match="no contract topics in namespace /heater3"):
        read_log(path, namespace="heater3")
    for ns, load_w in loads.items():
        got = list(read_log(path, namespace=ns.strip("/")))
        assert [(m.topic, m.problem, m.value["load_w"]) for m in got] == [
            (HOUSEHOLD.topic, None, load_w + k) for k in range(4)]
        assert list(recorded_steps(path, ns)) == [HOUSEHOLD.topic]
        assert [v["load_w"] for v in household_inputs(path, namespace=ns).values()] == [load_w + k for k in range(4)]


def test_the_launcher_options_of_each_loop(tmp_path, capsys):
    """--loops N names heater1..N; each loop gets the user's options but --loops, its own
    namespace, JSON file and Foxglove port; a namespace must be a ROS name and used once."""
    from ewh_control.launch.loops import child_argv
    from ewh_control.launch.single import parse_args

    assert parse_args(["--loops", "3"]).namespaces == ["/heater1", "/heater2", "/heater3"]
    assert parse_args(["--namespaces", "site/a"]).namespace == "/site/a"     # one: a plain run
    assert child_argv(["--days", "2", "--loo=3", "--log-level", "info", "--loops", "3"], "/heater2",
                      tmp_path / "2.json", 8766) == [
        "--days", "2", "--log-level", "info", "--namespaces", "/heater2", "--json", str(tmp_path / "2.json"),
        "--no-progress", "--foxglove", "8766"]
    for bad, says in ((["--loops", "0"], "--loops must be >= 1"),
                      (["--namespaces", "a", "a"], "each loop needs its own namespace"),
                      (["--namespace", "2nd"], "is not a ROS name"),
                      (["--namespace", "x", "--loops", "2"], "not both")):
        with pytest.raises(SystemExit):
            parse_args(bad)
        assert says in capsys.readouterr().err, bad


def test_more_loops_than_the_machine_holds_are_refused_before_any_starts(tmp_path, capsys, monkeypatch):
    """`--loops 10000` once started launchers until threads ran out: now it exits 2 naming the
    limit and why, and no launcher is started (any Popen of the loops fails this test)."""
    from ewh_control.launch import loops as launch_loops
    from ewh_control.launch import single as launch
    from ewh_control.launch.loops import LOOP_MEMORY_MB, available_memory_mb, loop_limit
    from msg_schemas.discovery import MAX_PARTICIPANTS

    def started(*args, **kwargs):
        raise AssertionError(f"a loop was started: {args}")

    monkeypatch.setattr(launch_loops.subprocess, "Popen", started)
    for argv, processes, one_process in ((["--loops", "10000"], 6, False),
                                         (["--loops", "500", "--one-process", "--no-record"], 1, True)):
        with pytest.raises(SystemExit) as exit_:
            launch.main([*argv, "--runs-dir", str(tmp_path / "runs"), "--days", "1"])
        limit, why = loop_limit(processes, one_process, available_memory_mb())
        err = capsys.readouterr().err
        assert exit_.value.code == 2 and f"{argv[1]} loops: this machine holds at most {limit} side by side: " \
               f"{why}" in err, err
    assert not (tmp_path / "runs").exists()
    # the limits themselves: participant ids per domain, and memory where it is scarcer
    assert loop_limit(6, False, None)[0] == MAX_PARTICIPANTS // 6 == 20
    assert loop_limit(5, False, 10**6)[0] == 24 and "120 participant ids" in loop_limit(5, False, 10**6)[1]
    assert loop_limit(6, True, None)[0] == 120
    few = loop_limit(6, False, 3 * LOOP_MEMORY_MB["separate processes"] + 1)
    assert few[0] == 3 and "MemAvailable" in few[1]
    assert available_memory_mb() is None or available_memory_mb() > 0
