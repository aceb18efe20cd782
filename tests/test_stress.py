"""The closed loop on a busy machine: beside CPU hogs, with one node reniced to 19, with the agent
stopped for 10 s, the launcher's recorded run equals the in-process run step for step, and the
recording holds every step of every topic. A second simulation on the same domain is refused;
an agent that leaves is replaced by the backup, counted, and the exit status says so.

Each run is short (2 simulated days): the point is the disturbance, not the length.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from ewh_control.agent.node import AgentNode
from ewh_control.launch.single import INTERRUPTED
from ewh_control.recording.analyze import STEP_RECORDS, RunLog
from ewh_control.recording.bag_reader import recorded_steps
from ewh_control.scoring.summary import Trace
from ewh_control.simulation.in_process import make_scenario, run_in_process
from msg_schemas.contract import CLOCK, EWH_COMMAND, EWH_POWER, EWH_STATE, HOUSEHOLD, RECORDS, DecidedBy

pytestmark = pytest.mark.stress

ROOT = Path(__file__).resolve().parents[1]
DAYS = 2
N_STEPS = DAYS * 96
HANG_GUARD_S = 600  # only against a hang; a loaded machine may be slow, and that is the point


def start_hogs(n: int = 2) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def stop_hogs(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.kill()
        p.wait()


@pytest.fixture
def hogs():
    """Two busy-loop processes beside the test, always killed."""
    procs = start_hogs()
    try:
        yield procs
    finally:
        stop_hogs(procs)


class Probe:
    """A node on the run's domain that counts the steps the plant ran (/ewh/power records)."""

    def __init__(self):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        from msg_schemas.rosnode import record_subscription

        rclpy.init()
        self.powers = set()
        self.node = Node("stress_probe")
        self.sub = record_subscription(self.node, EWH_POWER, lambda v: self.powers.add(v["stamp_s"]))
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)

    def spin_until(self, what, predicate, proc=None):
        deadline = time.monotonic() + HANG_GUARD_S
        while not predicate():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            assert proc is None or proc.poll() is None, f"the run ended before {what}"
            self.executor.spin_once(timeout_sec=0.05)

    def close(self):
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown()


@pytest.fixture
def probe(ros_domain):
    probe = Probe()
    try:
        yield probe
    finally:
        probe.close()


def launch_command(domain, runs: Path, *extra, days=DAYS) -> list[str]:
    """The launcher: hc, `days` days, recorded into `runs` unless told otherwise."""
    return [sys.executable, "-m", "ewh_control.launch.single", "--days", str(days), "--controller", "hc",
            "--runs-dir", str(runs), "--domain-id", str(domain), "--json", str(runs / "summary.json"),
            "--timeout", str(HANG_GUARD_S), *extra]


def launch(domain, runs: Path, *extra, days=DAYS) -> subprocess.Popen:
    return subprocess.Popen(launch_command(domain, runs, *extra, days=days), cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def child(parent: subprocess.Popen, module: str) -> int:
    """The pid of the launcher's node process running `module`."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (stat.parent / "cmdline").read_bytes().split(b"\0")
        except (OSError, IndexError, ValueError):
            continue
        if ppid == parent.pid and module.encode() in cmdline:
            return int(stat.parent.name)
    raise AssertionError(f"no {module} process under the launcher")


def started_child(parent: subprocess.Popen, module: str) -> int:
    """child(), once the launcher has started it (its threads are then reniced with it)."""
    deadline = time.monotonic() + HANG_GUARD_S
    while True:
        try:
            return child(parent, module)
        except AssertionError:
            assert parent.poll() is None and time.monotonic() < deadline, f"{module} never started"
            time.sleep(0.01)


def renice(pid: int, nice: int = 19) -> None:
    """Renice every thread of `pid` (Linux nice is per thread)."""
    for task in Path(f"/proc/{pid}/task").iterdir():
        os.setpriority(os.PRIO_PROCESS, int(task.name), nice)


def recorded_trace(folder: Path, scenario) -> Trace:
    """The run's Trace as its recording has it (first message of each stamp)."""
    (mcap,) = folder.glob("*.mcap")
    log = RunLog.read(mcap)
    trace = Trace.empty(scenario.n_steps)
    for record in STEP_RECORDS:
        for stamp, values in log.steps[record.topic].items():
            trace.set_step(round((stamp - scenario.house.start_s) / 900.0), values)
    return trace


def finish(proc: subprocess.Popen, runs: Path):
    out, _ = proc.communicate(timeout=HANG_GUARD_S)
    folders = [p for p in runs.iterdir() if p.is_dir()]
    return proc.returncode, out, folders


def run_problems(runs: Path, proc: subprocess.Popen, days=DAYS) -> list[str]:
    """Why a launcher run (hc, `days` days, recorded into `runs`) is not the in-process run:
    exit status, summary, every trace field, the bill, and every step of every recorded topic.
    Empty when identical."""
    code, out, folders = finish(proc, runs)
    if code != 0 or len(folders) != 1:
        return [f"exit status {code}, {len(folders)} run folder(s):\n{out}"]
    problems = [f"output lacks {s!r}" for s in ("recording complete", "the agent decided every step")
                if s not in out]
    scenario = make_scenario(days=days, controller="hc")
    expected = run_in_process(scenario)
    trace = recorded_trace(folders[0], scenario)
    problems += [f"trace field {name} differs" for name in Trace.__dataclass_fields__
                 if not np.array_equal(getattr(trace, name), getattr(expected.trace, name), equal_nan=True)]
    summary = json.loads((runs / "summary.json").read_text())
    if summary["tariff_monitor"]["bill_eur"] != expected.meter.bill().total_eur:
        problems.append(f"bill {summary['tariff_monitor']['bill_eur']}, expected {expected.meter.bill().total_eur}")
    if summary["asked_again_steps"] or summary["backup_steps"]:
        problems.append(f"steps not decided by the agent: {summary}")
    (mcap,) = folders[0].glob("*.mcap")
    wanted = {round(scenario.house.stamp_s(k) * 1e9) for k in range(scenario.n_steps)}
    steps = recorded_steps(mcap)
    problems += [f"recording: {topic} has {len(steps.get(topic, ()))} of {len(wanted)} steps"
                 for topic in [CLOCK.topic, *(r.topic for r in RECORDS)] if steps.get(topic) != wanted]
    return problems + ([out] if problems else [])


@pytest.mark.parametrize("slow, days", [(None, DAYS), ("ewh_control.agent.node", 1),
                                        ("ewh_control.recording.recorder_node", 1)])
def test_a_loop_beside_hogs_with_a_reniced_node_is_the_in_process_run(
        ros_domain, hogs, probe, tmp_path, slow, days):
    """A node at nice 19 beside busy loops crawls (one simulated day: minutes on a loaded
    machine); it is waited for, and nothing is lost."""
    proc = launch(ros_domain, tmp_path, days=days)
    if slow:  # as soon as its process exists: a short run may be over before a probe sees a step
        renice(started_child(proc, slow))
    assert run_problems(tmp_path, proc, days=days) == []


STOP_RUN_DAYS = 30  # long enough that the run is still going when the stop reaches the agent


def test_an_agent_stopped_for_10_s_is_waited_for_not_replaced(ros_domain, hogs, probe, tmp_path):
    proc = launch(ros_domain, tmp_path, days=STOP_RUN_DAYS)
    probe.spin_until("50 steps", lambda: len(probe.powers) >= 50, proc)
    agent = child(proc, "ewh_control.agent.node")
    os.kill(agent, signal.SIGSTOP)
    try:
        t_stop = time.monotonic()
        probe.spin_until("5 s of stop", lambda: time.monotonic() - t_stop >= 5.0)
        halfway = len(probe.powers)  # what was in flight at the stop has arrived by now
        probe.spin_until("10 s of stop", lambda: time.monotonic() - t_stop >= 10.0)
        assert len(probe.powers) == halfway < STOP_RUN_DAYS * 96  # the plant waited; no backup stepped in
    finally:
        os.kill(agent, signal.SIGCONT)
    assert run_problems(tmp_path, proc, days=STOP_RUN_DAYS) == []


def test_a_second_simulation_on_the_same_domain_is_refused(ros_domain, probe, tmp_path):
    """The first run is held at its start (its agent stopped before it joins the graph, so no
    step can run) while a second starts on its domain: the second is refused, naming the domain;
    the first then runs as if alone. Held at the start, not mid-run: a 2-day run may finish
    between any step the probe sees and the stop."""
    first_runs, second_runs = tmp_path / "first", tmp_path / "second"
    first_runs.mkdir()
    second_runs.mkdir()
    first = launch(ros_domain, first_runs)
    agent = started_child(first, "ewh_control.agent.node")
    os.kill(agent, signal.SIGSTOP)
    try:
        # the first run's other nodes are on the graph: a second run has something to see
        probe.spin_until("the first run's plant and playback", lambda: all(
            probe.node.count_publishers(t) for t in (EWH_STATE.topic, HOUSEHOLD.topic)), first)
        code, out, _ = finish(launch(ros_domain, second_runs, "--no-record"), second_runs)
        assert not probe.powers, "the first run stepped without its agent"
    finally:
        os.kill(agent, signal.SIGCONT)
    # refused by the launcher (it saw the first run's nodes) or, had discovery been slower, by
    # the second run's plant at its start-up
    assert code == 1 and "another simulation runs on" in out and "Traceback" not in out, out
    assert run_problems(first_runs, first) == []


def test_ctrl_c_while_the_recorder_is_behind_records_every_step_that_ran(launcher_output, ros_domain, tmp_path):
    """The recorder stopped (SIGSTOP) while the loop runs on, resumed, and the launcher
    interrupted at once: each node waits for its messages to be acknowledged before it goes, so
    the recording holds every step of every topic that the summary reports."""
    Output, PROGRESS, ABORTS = launcher_output
    proc = subprocess.Popen(launch_command(ros_domain, tmp_path, days=365), cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)   # bytes, for Output
    out = Output(proc.stdout)
    try:
        def steps_shown(text, at_least):
            shown = [int(m.group(1)) for m in PROGRESS.finditer(text)]
            return shown[-1] if shown and shown[-1] >= at_least else None

        # the launcher shows steps once it has them all: its own subscriptions are matched
        shown = out.wait_for(lambda text: steps_shown(text, 100), HANG_GUARD_S, "100 steps shown")
        recorder = child(proc, "ewh_control.recording.recorder_node")
        os.kill(recorder, signal.SIGSTOP)
        try:
            out.wait_for(lambda text: steps_shown(text, shown + 500), HANG_GUARD_S, "500 more steps")
        finally:
            os.kill(recorder, signal.SIGCONT)
        proc.send_signal(signal.SIGINT)  # the launcher only, as Ctrl-C reaches it (nodes: own group)
        proc.wait(timeout=HANG_GUARD_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    out.thread.join(10)
    assert proc.returncode == INTERRUPTED, out.text
    steps = json.loads((tmp_path / "summary.json").read_text())["steps"]
    assert shown + 500 <= steps < 365 * 96, out.text
    assert f"every topic has all {steps} steps" in out.text and "WARNING" not in out.text, out.text
    scenario = make_scenario(days=365, controller="hc")
    wanted = {round(scenario.house.stamp_s(k) * 1e9) for k in range(steps)}
    (folder,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    recorded = recorded_steps(next(folder.glob("*.mcap")))
    for topic in [CLOCK.topic, *(r.topic for r in RECORDS)]:
        assert wanted <= recorded[topic], f"{topic}: {len(wanted - recorded[topic])} steps missing"


LEAVE_AFTER = 60


class LeavingAgent(AgentNode):
    """The real agent, whose command publisher leaves the ROS graph after LEAVE_AFTER decisions
    (as a crashed agent's would)."""

    def publish(self, commands: list[dict]) -> None:
        if self.core.decisions <= LEAVE_AFTER:
            super().publish(commands)
        elif self.command_pub is not None:
            self.destroy_publisher(self.command_pub)
            self.command_pub = None


def test_an_agent_that_leaves_is_replaced_by_the_backup_counted_and_the_exit_status_says_so(
        ros_domain, tmp_path, capfd):
    from ewh_control.launch.single import NODES, simulate

    scenario = make_scenario(days=1, controller="hc")
    args = SimpleNamespace(house="default", seed=0, first_day=0.0, days=1.0, step_timeout=0.05,
                           timeout=HANG_GUARD_S, one_process=True, log_level="error", record=True,
                           runs_dir=tmp_path, json=tmp_path / "summary.json")
    nodes = {**NODES, "agent": ("test_stress", "LeavingAgent")}
    assert simulate(scenario, args, "default", nodes) == 1
    out = capfd.readouterr().out
    n_backup = scenario.n_steps - LEAVE_AFTER
    assert f"{n_backup} step(s) decided by the plant's backup H" in out and "WARNING" in out, out
    assert "recording complete" in out, out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["backup_steps"] == n_backup and summary["asked_again_steps"] == 0
    (folder,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    trace = recorded_trace(folder, scenario)
    expected = run_in_process(scenario).trace
    np.testing.assert_array_equal(trace.decided_by[:LEAVE_AFTER], DecidedBy.AGENT)
    np.testing.assert_array_equal(trace.decided_by[LEAVE_AFTER:], DecidedBy.BACKUP)
    assert np.isnan(trace.u[LEAVE_AFTER:]).all()   # no command: the agent was gone
    # HC is Eq. 10 itself, so the backup's steps heat exactly as the agent would have
    for name in ("u_applied", "p_ewh_w", "t_mean_c", "draw_l"):
        np.testing.assert_array_equal(getattr(trace, name), getattr(expected, name), err_msg=name)
    steps = recorded_steps(next(folder.glob("*.mcap")))
    assert len(steps[EWH_COMMAND.topic]) == LEAVE_AFTER


UNANSWERED = {10, 40, 41}  # steps whose first ask the agent lets pass


class HardOfHearingAgent(AgentNode):
    """The real agent, whose command for each step in UNANSWERED goes out only when the plant
    asks again (its first answer is lost, as over a lossy link)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.start_s = make_scenario(days=1, controller="hc").house.start_s
        self.let_pass = set(UNANSWERED)

    def publish(self, commands: list[dict]) -> None:
        for command in commands:
            k = round((command["stamp_s"] - self.start_s) / 900.0)
            if k in self.let_pass:
                self.let_pass.discard(k)
            else:
                super().publish([command])


def test_steps_decided_on_a_second_ask_are_counted_and_the_exit_status_says_so(ros_domain, tmp_path, capfd):
    from ewh_control.launch.single import NODES, simulate

    scenario = make_scenario(days=1, controller="hc")
    # asked again after 2 s without an answer (an opt-in of the plant): long enough that only
    # the lost answers are asked for again, not a slow one
    args = SimpleNamespace(house="default", seed=0, first_day=0.0, days=1.0, step_timeout=2.0,
                           timeout=HANG_GUARD_S, one_process=True, log_level="error", record=True,
                           runs_dir=tmp_path, json=tmp_path / "summary.json",
                           node_params={"plant": {"max_retries": 2}})
    nodes = {**NODES, "agent": ("test_stress", "HardOfHearingAgent")}
    assert simulate(scenario, args, "default", nodes) == 1
    out = capfd.readouterr().out
    assert f"{len(UNANSWERED)} step(s) decided only after the plant published them again" in out, out
    assert "WARNING" in out and "recording complete" in out, out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["asked_again_steps"] == len(UNANSWERED) and summary["backup_steps"] == 0
    (folder,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    trace = recorded_trace(folder, scenario)
    asked_again = np.flatnonzero(trace.decided_by == DecidedBy.ASKED_AGAIN)
    assert set(asked_again) == UNANSWERED
    assert (np.delete(trace.decided_by, asked_again) == DecidedBy.AGENT).all()
    expected = run_in_process(scenario).trace   # the same decisions, only later
    for name in ("u", "u_applied", "p_ewh_w", "t_mean_c", "draw_l"):
        np.testing.assert_array_equal(getattr(trace, name), getattr(expected, name), err_msg=name)
