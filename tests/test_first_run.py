"""The first run as a new user meets it: progress, Ctrl-C, --house FILE, --help, the bootstrap.

Nothing here sleeps and hopes: each test waits for what the program prints (a progress line, a
start-up line), with generous limits only as a guard against hangs.
"""

import json
import os
import re
import signal
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader

from ewh_control.launch import single as launch
from ewh_control.recording.bag_reader import read_log
from ewh_control.simulation.in_process import make_scenario, run_in_process
from ewh_sim.household import default_house
from msg_schemas.contract import EWH_POWER

ROOT = Path(__file__).resolve().parents[1]
PROGRESS = re.compile(r"simulating: +\d+%\|[^|]*\| (\d+)/(\d+) steps, at (\d{4}-\d\d-\d\d \d\d:\d\d) "
                      r"\[[\d:]+<[\d:?]+, +[\d.?]+ ?(step/s|s/step)\]")


BRUSSELS = ZoneInfo("Europe/Brussels")


def _measured_csv(path: Path, quarters: int, drop: range = range(0)) -> Path:
    """A plausible measured file: `quarters` 15-min rows from 1 October 2021, local time."""
    t = pd.date_range("2021-10-01 00:00", periods=quarters, freq="15min", tz="Europe/Brussels")
    k = np.arange(quarters)
    frame = pd.DataFrame({"timestamp": [x.isoformat() for x in t],
                          "pv_w": np.clip(3000 * np.sin(2 * np.pi * (k % 96 - 24) / 96 / 1.5), 0, None).round(1),
                          "load_w": 350.0 + 400.0 * (k % 96 > 70), "draw_l": 6.0 * (k % 8 == 0)})
    path.parent.mkdir(parents=True, exist_ok=True)
    frame.drop(index=list(drop)).to_csv(path, index=False)
    return path


# --- Ctrl-C -----------------------------------------------------------------------------


@pytest.mark.parametrize("one_process", [False, True])
def test_ctrl_c_stops_the_run_cleanly_and_summarizes_the_part_that_ran(launcher_output, ros_domain, dds_shm_cleanup,
                                                                       tmp_path, one_process):
    """SIGINT once steps ran: exit 130, no traceback or abort anywhere, a closed MCAP, and a
    summary of exactly the steps that ran (its element energy equals the recording's)."""
    Output, PROGRESS, ABORTS = launcher_output
    runs = tmp_path / "runs"
    cmd = [sys.executable, "-m", "ewh_control.launch.single", "--controller", "hc", "--runs-dir", str(runs),
           "--domain-id", str(ros_domain)] + (["--one-process"] if one_process else [])
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)  # its own group, as a shell job
    out, err = Output(proc.stdout), Output(proc.stderr)
    try:
        def progressed(text):
            lines = [m for m in PROGRESS.finditer(text) if int(m.group(1)) >= 100]
            return lines[-1] if lines else None

        seen = err.wait_for(progressed, 180, "100 steps on the progress bar")
        reached = datetime.fromtimestamp(default_house().start_s + 900 * int(seen.group(1)), BRUSSELS)
        assert int(seen.group(2)) == 365 * 96 and seen.group(3) == f"{reached:%Y-%m-%d %H:%M}", seen.group(0)
        assert "recording to " in out.text
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C at a terminal sends
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    out.thread.join(10)
    err.thread.join(10)
    text = out.text + err.text
    assert proc.returncode == launch.INTERRUPTED, text
    for word in ABORTS:
        assert word not in text, text
    (folder,) = runs.iterdir()
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["steps_planned"] == 365 * 96
    steps = summary["steps"]
    assert int(seen.group(1)) <= steps < 365 * 96
    assert f"interrupted after {steps} of {365 * 96} steps" in out.text
    assert f"recorded to {folder}/" in out.text and "bill " in out.text
    (mcap,) = folder.glob("*.mcap")
    with mcap.open("rb") as f:  # closed: summary section and footer present
        stats = make_reader(f).get_summary().statistics
    assert stats.message_count >= 6 * steps
    start_s = default_house(days=1).start_s
    power = {m.value["stamp_s"]: m.value["p_ewh_w"] for m in read_log(mcap, [EWH_POWER.topic])}
    ran = [power[start_s + 900.0 * k] for k in range(steps)]
    assert summary["ewh_kwh"] == pytest.approx(sum(ran) * 0.25 / 1000, rel=1e-12)


# --- a node that cannot start ------------------------------------------------------------------


def test_a_node_that_fails_at_start_shows_only_its_own_error(launcher_output, ros_domain, dds_shm_cleanup, tmp_path):
    """The Foxglove port is taken: that error, and the launcher's, are all the user reads; the
    nodes the launcher then stops, some still importing, print no traceback. Nothing was
    recorded, so no run folder stays. A port out of range is refused before anything starts."""
    Output, PROGRESS, ABORTS = launcher_output
    import socket

    cmd = [sys.executable, "-m", "ewh_control.launch.single", "--days", "1", "--controller", "hc", "--no-progress",
           "--runs-dir", str(tmp_path / "runs"), "--domain-id", str(ros_domain)]
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        out = subprocess.run([*cmd, "--foxglove", str(port)], cwd=ROOT, capture_output=True, text=True,
                             timeout=300)
    assert out.returncode == 1, out.stdout + out.stderr
    assert f"error: parameter port: cannot serve Foxglove on 127.0.0.1:{port}" in out.stderr, out.stderr
    assert "error: node(s) exited early: {'foxglove': 2}" in out.stderr, out.stderr
    for word in ABORTS + ("ImportError", "Error in atexit"):
        assert word not in out.stdout + out.stderr, out.stderr
    assert list((tmp_path / "runs").iterdir()) == []
    for bad, says in ((["--foxglove", "70000"], "--foxglove 70000: a port must be within 0..65535"),
                      (["--foxglove", "65535", "--loops", "2"], "for each loop (PORT + k)")):
        out = subprocess.run([*cmd, *bad], cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert out.returncode == 2 and says in out.stderr and "Traceback" not in out.stderr, out.stderr


def test_the_progress_bar_ends_at_the_last_step(launcher_output, ros_domain, tmp_path):
    """A finished run leaves the bar at 100 %, its last step's date, not at the last look."""
    Output, PROGRESS, ABORTS = launcher_output
    out = subprocess.run([sys.executable, "-m", "ewh_control.launch.single", "--days", "1", "--controller", "hc",
                          "--one-process", "--no-record", "--domain-id", str(ros_domain)],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    last = list(PROGRESS.finditer(out.stderr))[-1]
    end = datetime.fromtimestamp(default_house().start_s + 900 * 96, BRUSSELS)
    assert (last.group(1), last.group(2), last.group(3)) == ("96", "96", f"{end:%Y-%m-%d %H:%M}"), out.stderr


# --- --house FILE ---------------------------------------------------------------------------


def test_house_file_runs_whole_from_the_callers_directory_into_a_folder_named_by_its_stem(
        ros_domain, dds_shm_cleanup, tmp_path):
    """`scripts/run --house data/my_house.csv` from elsewhere: the whole file (2.5 days), the
    path taken from the caller's directory, the run folder named `..._my_house_hc_2.5d`."""
    _measured_csv(tmp_path / "data" / "my_house.csv", 240)
    out = subprocess.run([str(ROOT / "scripts" / "run"), "--house", "data/my_house.csv", "--controller", "hc",
                          "--one-process", "--runs-dir", "runs", "--domain-id", str(ros_domain),
                          "--no-progress"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    (folder,) = (tmp_path / "runs").iterdir()
    assert re.fullmatch(r"\d{8}T\d{6}Z_my_house_hc_2\.5d", folder.name), folder.name
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["steps"] == 240
    expected = run_in_process(make_scenario(str(tmp_path / "data" / "my_house.csv"), days=0, controller="hc"))
    assert summary["bill_eur"]["total_eur"] == expected.meter.bill().total_eur


def test_days_beyond_a_file_are_refused_saying_how_many_there_are(tmp_path, capsys):
    path = _measured_csv(tmp_path / "short.csv", 292)  # 3.04 days
    assert launch.main(["--house", str(path), "--days", "4", "--no-record"]) == 2
    assert "the data have 3.04 days; use --days 3, or 0 for all of it" in capsys.readouterr().err
    assert launch.main(["--house", str(path), "--days", "2", "--first-day", "2", "--no-record"]) == 2
    assert "1.04 days from day 2 on; use --days 1" in capsys.readouterr().err
    assert make_scenario(str(path), days=0).n_steps == 292
    assert make_scenario(str(path), days=0, first_day=1).n_steps == 292 - 96
    assert make_scenario("house1", days=0, first_day=360).n_steps == 5 * 96


def test_gap_policy_is_a_launcher_option_and_the_gap_error_names_it(tmp_path, capsys):
    path = _measured_csv(tmp_path / "gappy.csv", 192, drop=range(50, 54))
    assert launch.main(["--house", str(path), "--no-record"]) == 2
    err = capsys.readouterr().err
    assert "4 missing 900 s interval(s)" in err and "--gap-policy zero|interpolate" in err
    args = launch.parse_args(["--house", str(path), "--gap-policy", "interpolate"])
    scenario = make_scenario(args.house, days=args.days, gap_policy=args.gap_policy)
    assert scenario.n_steps == 192
    assert launch.node_parameters(scenario, args)["playback"]["gap_policy"] == "interpolate"
    node = subprocess.run([sys.executable, "-m", "ewh_sim.playback_node", "--ros-args", "-p",
                           f"house:={path}"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert node.returncode == 2 and "-p gap_policy:=zero|interpolate" in node.stderr, node.stderr


def test_launcher_help_names_house_name_or_file_and_the_gap_policy(capsys):
    with pytest.raises(SystemExit) as exit_:
        launch.parse_args(["--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert "--house NAME|FILE" in text and "--gap-policy {refuse,zero,interpolate}" in text
    assert "--no-progress" in text
    with pytest.raises(SystemExit):   # rcl would refuse it with a traceback, nodes started
        launch.parse_args(["--log-level", "loud"])
    assert "argument --log-level: invalid choice: 'loud'" in capsys.readouterr().err


# --- the default house ------------------------------------------------------------------------


def test_default_house_is_one_fixed_year_whose_first_week_a_7_day_run_sees():
    year, week = default_house(), default_house(days=7)
    for field in ("pv_w", "load_w", "draw_l"):
        np.testing.assert_array_equal(getattr(week, field), getattr(year, field)[:7 * 96], err_msg=field)
    a, b = make_scenario(days=7, controller="hc"), make_scenario(days=0, controller="hc")
    assert b.n_steps == 365 * 96
    for got, want in zip(a.forecast, b.forecast):
        np.testing.assert_array_equal(got, want[:7 * 96])
    short = run_in_process(a).trace
    longer = run_in_process(make_scenario(days=14, controller="hc")).trace
    np.testing.assert_array_equal(short.u, longer.u[:7 * 96])
    np.testing.assert_array_equal(short.t_top_c, longer.t_top_c[:7 * 96])
    with pytest.raises(ValueError, match="default house is one year"):
        default_house(days=366)


def test_datasets_summary_lists_the_default_house():
    out = subprocess.run([sys.executable, "-m", "ewh_sim.datasets", "summary"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert re.search(r"^default: 365 days, PV [\d.]+ kWh", out.stdout, re.M), out.stdout
    assert "house5: 365 days" in out.stdout


# --- node executables -------------------------------------------------------------------------


def entry_points() -> dict[str, str]:
    """setup.py's console scripts: executable name -> module."""
    text = (ROOT / "setup.py").read_text()
    return dict(re.findall(r'"(\w+) = ([\w.]+):main"', text))


NODES = ("agent", "plant", "playback", "tariff_monitor", "recorder", "mqtt_bridge", "p1_reader")
PARAM_LINE = re.compile(r"^  (\w+) \((\w+), (.*?)\)(?:: (.*))?$")


@pytest.mark.parametrize("exe", NODES)
def test_node_executables_list_their_parameters_on_help_and_exit(tmp_path, exe):
    """--help prints every parameter with a description and exits 0 at once, starting nothing
    (no file written, nothing opened), also with parameters that would stop the node."""
    module = entry_points()[exe]
    out = subprocess.run([sys.executable, "-m", module, "--help"], cwd=tmp_path, capture_output=True,
                         text=True, timeout=60, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stdout + out.stderr
    assert "Traceback" not in out.stderr and list(tmp_path.iterdir()) == []
    lines = [PARAM_LINE.match(line) for line in out.stdout.splitlines() if line.startswith("  ")]
    params = {m.group(1): m for m in lines if m}
    assert len(params) >= 3 and "use_sim_time" in params, out.stdout
    undescribed = [name for name, m in params.items() if not m.group(4)]
    assert not undescribed, f"{exe}: parameters without a description: {undescribed}"


def test_help_applies_the_given_parameters(tmp_path):
    """The parameters listed are those the given values declare (rbc on the wall clock)."""
    out = subprocess.run([sys.executable, "-m", "ewh_control.agent.node", "--help", "--ros-args", "-p",
                          "controller:=rbc", "-p", "clock_mode:=wall"], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "  t_rbc_h (float, 11.0): " in out.stdout and "  period_s (float, 900.0): " in out.stdout
    assert "  controller (str, 'rbc'): " in out.stdout
    replay = subprocess.run([sys.executable, "-m", "ewh_control.launch.replay", "--ros-args", "--help"],
                            cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert replay.returncode == 0 and "  recording (str, ''): " in replay.stdout, replay.stderr


@pytest.mark.parametrize("exe, params, shown", [
    ("agent", ["controller:=rbc", "t_rbc_h:=12.0"], "t_rbc_h=12.0"),
    ("plant", ["n_steps:=4"], "n_steps=4"),
    ("playback", ["days:=1"], "days=1"),
    ("tariff_monitor", ["peak_floor_kw:=3.0"], "peak_floor_kw=3.0"),
    ("recorder", ["output:=OUT/r_0.mcap"], "output='OUT/r_0.mcap'"),
    ("p1_reader", ["source:=tcp://127.0.0.1:9"], "source='tcp://127.0.0.1:9'"),
])
def test_nodes_log_their_effective_parameters_once_and_stop_cleanly_on_sigint(launcher_output,
        ros_domain, dds_shm_cleanup, tmp_path, exe, params, shown):
    Output, PROGRESS, ABORTS = launcher_output
    params = [p.replace("OUT", str(tmp_path)) for p in params]
    shown = shown.replace("OUT", str(tmp_path))
    cmd = [sys.executable, "-m", entry_points()[exe], "--ros-args"]
    for p in params:
        cmd += ["-p", p]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    out, err = Output(proc.stdout), Output(proc.stderr)
    try:
        line = err.wait_for(lambda t: re.search(r"started with (.*)", t), 60, "the start-up line")
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err.thread.join(10)
    assert shown in line.group(1) and "use_sim_time=" in line.group(1)
    assert err.text.count("started with") == 1
    if exe == "playback":   # the data's first step in the house's local time, not epoch seconds
        assert "household default: 96 steps of 900 s from 2021-10-01 00:00 CEST (Europe/Brussels)" \
            in err.text, err.text
    assert proc.returncode == 0, err.text
    for word in ABORTS:
        assert word not in err.text + out.text, err.text


def test_in_process_nodes_log_at_the_chosen_level_from_the_start(ros_domain, tmp_path):
    """--one-process builds the nodes in the launcher: at the default level (warn) none of their
    start-up lines shows (the playback's used to, built before its level was set); at info each
    shows, the playback's with the house's local date."""
    cmd = [sys.executable, "-m", "ewh_control.launch.single", "--days", "1", "--controller", "hc", "--no-record",
           "--one-process", "--no-progress", "--domain-id", str(ros_domain)]
    quiet = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert quiet.returncode == 0 and "[INFO]" not in quiet.stderr, quiet.stderr
    told = subprocess.run([*cmd, "--log-level", "info"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert told.returncode == 0, told.stderr
    assert "[household_playback]: household default: 96 steps of 900 s from 2021-10-01 00:00 CEST " \
           "(Europe/Brussels)" in told.stderr, told.stderr
    for node in ("ewh_plant", "household_playback", "ewh_agent", "tariff_monitor"):
        assert re.search(rf"\[{node}\]: started with ", told.stderr), (node, told.stderr)


# --- bootstrap --------------------------------------------------------------------------------


def test_bootstrap_says_each_stage_and_nothing_once_done(tmp_path):
    """A first bootstrap prints one line per stage (with its duration); an up-to-date one is
    silent. The interpreter is a logging stand-in: the stages, not pip, are under test."""
    (tmp_path / "scripts").mkdir()
    script = tmp_path / "scripts" / "bootstrap"
    script.write_text((ROOT / "scripts" / "bootstrap").read_text())
    script.chmod(0o755)
    (tmp_path / "requirements.lock").write_text("numpy==2.4.0\n# comment\ntqdm==4.70.1\n")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    python = bin_dir / "python3.11"
    python.write_text('#!/bin/sh\necho "$0 $*" >> "$LOG"\n'
                      'if [ "$1 $2" = "-m venv" ]; then mkdir -p "$3/bin"; cp "$0" "$3/bin/python"; fi\n')
    python.chmod(0o755)
    (bin_dir / "mosquitto").write_text("#!/bin/sh\n")
    (bin_dir / "mosquitto").chmod(0o755)
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}", "PYTHON": str(python),
           "LOG": str(tmp_path / "calls.log")}
    first = subprocess.run([str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert first.returncode == 0, first.stderr
    lines = first.stderr.splitlines()
    assert [line.split(" ...")[0].split(" (")[0] for line in lines] == [
        "bootstrap: creating .venv with " + str(python), "bootstrap: .venv created",
        "bootstrap: installing pip 26.3",
        "bootstrap: installing the 2 pinned packages of requirements.lock into .venv",
        "bootstrap: packages installed"], lines
    assert "-r requirements.lock" in (tmp_path / "calls.log").read_text()
    again = subprocess.run([str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert again.returncode == 0 and again.stderr == ""


def _children(pid: int) -> list[int]:
    """Processes whose parent is `pid` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return False
    return fields[0] != "Z"


def test_nodes_stop_by_themselves_when_the_launcher_is_killed(launcher_output, ros_domain, dds_shm_cleanup, tmp_path):
    """SIGKILL leaves the launcher no chance to stop its nodes (in their own process groups):
    each sees its launcher gone and stops, rather than waiting forever."""
    Output, PROGRESS, ABORTS = launcher_output
    cmd = [sys.executable, "-m", "ewh_control.launch.single", "--controller", "hc", "--no-record",
           "--domain-id", str(ros_domain)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    err = Output(proc.stderr)
    try:
        err.wait_for(lambda t: [m for m in PROGRESS.finditer(t) if int(m.group(1)) >= 50], 180,
                     "50 steps on the progress bar")
        nodes = _children(proc.pid)
        assert len(nodes) == 4, nodes
        proc.kill()
        proc.wait()
        deadline = time.monotonic() + 60
        while any(_alive(n) for n in nodes) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = [n for n in nodes if _alive(n)]
    finally:
        for n in _children(proc.pid) + [n for n in locals().get("nodes", []) if _alive(n)]:
            os.kill(n, signal.SIGKILL)
    assert not left, f"nodes still running after their launcher was killed: {left}"


def test_the_collector_counts_leading_steps_with_their_tariff_and_backup_steps(ros_domain):
    """What the bar shows is what an interrupted run's summary covers: steps from the first one
    with every record and the tariff after them; a step the backup decided needs no command."""
    from ewh_control.launch.collector import STEP_RECORDS, Collector
    from msg_schemas.contract import EWH_COMMAND, DecidedBy
    from msg_schemas.rosnode import init

    init(["test"])
    try:
        c = Collector(start_s=0.0, step_s=900.0, n_steps=4)
        for k in range(4):
            for r in STEP_RECORDS:
                if r is EWH_COMMAND and k == 1:
                    continue   # the agent was gone: the plant's backup decided step 1
                values = dict.fromkeys(r.fields, 0.0) | {"stamp_s": 900.0 * k}
                if r is EWH_POWER:
                    values["decided_by"] = float(DecidedBy.BACKUP if k == 1 else DecidedBy.AGENT)
                c.on_record(r, values, received_ns=k)
        assert c.complete_steps == 4 and c.leading_steps() == 0   # no tariff yet
        for k in (0, 1, 3):
            c.on_tariff({"stamp_s": 900.0 * k}, received_ns=10 + k)
        assert c.leading_steps() == 2 and not c.done   # step 2's tariff is behind
        c.on_tariff({"stamp_s": 1800.0}, received_ns=20)
        assert c.leading_steps() == 4 and c.done
        c.destroy_node()
    finally:
        import rclpy
        rclpy.try_shutdown()
