"""Launcher: run the closed-loop ROS 2 simulation and print its summary (ROS 2 `launch` stand-in).

By default the plant, household playback, agent and tariff monitor run as separate processes
(as `ros2 run` would start them); `--one-process` runs them in this process on one executor.
A collector node here records every step's records, so the summary is computed from what went
over the wire, and the tariff monitor's own final figures are checked against it.

Every run is recorded (unless `--no-record`) by the recorder node, as its own process or in this
one, into `runs/<UTC time>_<house>_<controller>_<days>d/`: the MCAP, rosbag2's metadata.yaml and
summary.json. The plant starts only once the recorder is subscribed, and the launcher compares
what was recorded per topic with the steps that ran.

While it runs a progress bar (stderr) shows the steps done, the simulated date, steps/s and the
time left. Ctrl-C (SIGINT) or SIGTERM ends the run cleanly: the nodes stop (the recorder last,
so the file is closed with everything published), and the summary of the steps that ran is
printed and written; the exit status is then 130.

Nothing here hurries a live node: the run waits for every node (a slow recorder too) as long as
it is alive; a node process that exits, or the plant stopping the run (a peer gone), ends it with
an error. A run refuses to start on a ROS domain where another simulation publishes contract
topics in the same namespace. The exit status is 1 when any step was not decided by the agent
as first asked, the recording misses a step, or the tariff monitor disagrees with the trace.

`--namespace NS` puts the whole loop (its nodes, topics and clock) under the ROS namespace NS;
`--namespaces A B ...` or `--loops N` runs several such loops side by side on one domain, one
launcher process each (ewh_control.launch.loops), each with its own summary and run folder.

The run on ROS (collector, progress, waits) is ewh_control.launch.run's; starting and stopping
the node processes is ewh_control.launch.nodes's.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
from datetime import datetime, timezone
from pathlib import Path

from ewh_control.agent.registry import controller_class, plant_fields
from ewh_control.atomic import write_json_atomically
from ewh_control.launch import params_file
from ewh_control.launch.nodes import FOXGLOVE, NODES, ros_args, start_processes, stop_processes  # noqa: F401
from ewh_control.launch.run import RunInterrupted, run_ros
from ewh_control.scoring.summary import format_summary, meter_trace, summarize, undecided_steps
from ewh_control.simulation.in_process import Scenario, make_scenario
from ewh_sim.importer import GAP_POLICIES, is_household_file
from msg_schemas.contract import namespace_of

INTERRUPTED = 130  # exit status of a run stopped by SIGINT/SIGTERM (128 + SIGINT, as shells report)


def node_parameters(scenario: Scenario, args, recording: Path | None = None) -> dict[str, dict]:
    """ROS parameters of each node for this scenario.

    No node takes use_sim_time: each acts on its records' stamps, never on its node clock, and
    each node on simulated time would add a /clock reader (a TimeSource) to every step's
    critical path. With `recording` (the .mcap path) a recorder node is added, and the plant
    also waits for it.
    """
    house = scenario.house
    # The tariff monitor, the collector, the recorder and a learning agent read /ewh/power.
    learning = bool(scenario.controller_params.get("learn_online", False))
    power_subscribers = 2 + bool(recording) + learning
    params = {
        "plant": {"start_s": house.start_s, "n_steps": len(house),
                  "t_init_c": scenario.t_init_c, "min_power_subscribers": power_subscribers,
                  "timeout_s": args.step_timeout},
        # the days the scenario loaded (0: all of the data), so both see the same forecast days
        "playback": {"house": args.house, "seed": args.seed,
                     "days": math.ceil(args.first_day + args.days) if args.days else 0,
                     "gap_policy": getattr(args, "gap_policy", "refuse")},
        "agent": {"controller": scenario.controller, **scenario.controller_params,
                  **agent_tank_params(scenario)},
        "tariff_monitor": {},
    }
    if recording:
        params["recorder"] = {"output": str(recording), "stop_after_steps": len(house)}
    return params


def agent_tank_params(scenario: Scenario) -> dict:
    """The plant's TankParams for an agent whose controller plans with the tank (mpc), so both
    nodes run the same heater; nothing for the others."""
    if not plant_fields(controller_class(scenario.controller), tank=scenario.tank):
        return {}
    return dataclasses.asdict(scenario.tank)


def run_folder(runs_dir: Path, house: str, controller: str, days: float, namespace: str = "/") -> Path:
    """A new run folder `<UTC time>_[<namespace>_]<house>_<controller>_<days>d` under `runs_dir`."""
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    ns = namespace.strip("/").replace("/", "-")
    base = runs_dir / f"{stamp}_{ns + '_' if ns else ''}{house}_{controller}_{days:.4g}d"
    folder, n = base, 1
    while folder.exists():
        n += 1
        folder = base.with_name(f"{base.name}-{n}")
    folder.mkdir(parents=True)
    return folder


def controller_param(text: str) -> tuple[str, str]:
    """NAME=VALUE from the command line (typed later, by the controller's fields)."""
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    return name, value


def typed_controller_params(controller: str, pairs: list[tuple[str, str]]) -> dict:
    """--param values as the types of the controller's fields (bool, int, float or str), so the
    ROS parameters get the types the agent node declares; ValueError naming a bad one."""
    fields = {f.name: f for f in dataclasses.fields(controller_class(controller))
              if f.default is not dataclasses.MISSING}  # band, tank: the run's own, not parameters
    out = {}
    for name, text in pairs:
        if name not in fields:
            raise ValueError(f"--param {name}: controller {controller!r} has no such parameter; "
                             f"it has {', '.join(sorted(fields))}")
        kind = type(fields[name].default)
        try:
            if kind is bool:
                out[name] = {"true": True, "false": False}[text.lower()]
            elif kind in (int, float):
                out[name] = kind(text)
            else:
                out[name] = text
        except (KeyError, ValueError):
            expected = {bool: "true or false", int: "an integer", float: "a number"}[kind]
            raise ValueError(f"--param {name}={text}: expected {expected}") from None
    return out


def parse_args(argv=None, defaults: dict | None = None):
    """The options; `defaults` (from a --params-file) replace the built-in defaults."""
    p = argparse.ArgumentParser(prog="simulate", description=__doc__.splitlines()[0],
                                epilog="Ctrl-C stops the run cleanly and summarizes the part that ran. "
                                       "Details: docs/running.md.")
    p.add_argument("--days", type=float, default=0,
                   help="simulated days (default 0: all of the house data from --first-day on, "
                        "365 for a built-in house, the whole file for --house FILE)")
    p.add_argument("--first-day", type=float, default=0, help="days into the house data to start")
    p.add_argument("--house", default="default", metavar="NAME|FILE",
                   help="built-in house (default, training, house1..house5) or a CSV/Parquet file "
                        "of measured data (docs/data-format.md); a relative path is taken from "
                        "the current directory")
    p.add_argument("--gap-policy", choices=GAP_POLICIES, default="refuse",
                   help="missing intervals in a --house FILE: refuse (default), zero (no PV, mean "
                        "load, no draw) or interpolate")
    p.add_argument("--seed", type=int, default=0, help="seed of the generated default house")
    p.add_argument("--controller", default="ppo",
                   help="agent controller: hc, rbc, ppo or mpc (default ppo: the shipped expert actor)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", type=controller_param,
                   help="a controller parameter, e.g. --param t_rbc_h=10 (repeatable)")
    p.add_argument("--one-process", action="store_true", help="all nodes in this process")
    p.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID for this run (default: environment)")
    p.add_argument("--namespace", default="/", metavar="NS",
                   help="ROS namespace of the loop's nodes and topics (default /), e.g. heater1")
    loops = p.add_mutually_exclusive_group()
    loops.add_argument("--namespaces", nargs="+", metavar="NS",
                       help="run one loop per namespace side by side on this domain, each with "
                            "its own summary and run folder")
    loops.add_argument("--loops", type=int, metavar="N",
                       help="run N loops side by side: namespaces heater1 .. heaterN")
    p.add_argument("--step-timeout", type=float, default=1.0,
                   help="wall seconds between the plant's looks at the ROS graph while a step "
                        "waits (a gone peer is found within this; a live one is waited for)")
    p.add_argument("--timeout", type=float,
                   help="wall seconds before the run is abandoned (default: none; a live run is "
                        "waited for, a node that exits ends it)")
    p.add_argument("--json", type=Path, help="also write the summary to this JSON file (atomically)")
    p.add_argument("--log-level", default="warn", type=str.lower,
                   choices=("debug", "info", "warn", "error", "fatal"), help="ROS log level of the nodes")
    p.add_argument("--no-record", dest="record", action="store_false",
                   help="do not record the run (default: record it to MCAP under --runs-dir)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"),
                   help="folder of the run folders (default ./runs)")
    p.add_argument("--params-file", type=Path,
                   help="ROS 2 parameter file for the nodes (e.g. config/simulation.yaml); the options "
                        "above still win")
    p.add_argument("--foxglove", type=int, metavar="PORT",
                   help="also serve the topics to Foxglove on ws://127.0.0.1:PORT (0: a free port)")
    p.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bar on stderr")
    p.set_defaults(**(defaults or {}))
    args = p.parse_args(argv)
    if args.days < 0 or args.first_day < 0:
        p.error("--days and --first-day must be >= 0")
    if args.loops is not None and args.loops < 1:
        p.error("--loops must be >= 1")
    try:
        args.namespace = namespace_of(args.namespace)
        if args.loops is not None:
            args.namespaces = [f"heater{k}" for k in range(1, args.loops + 1)]
        if args.namespaces is not None:
            args.namespaces = [namespace_of(ns) for ns in args.namespaces]
    except ValueError as err:
        p.error(str(err))
    if args.foxglove is not None and not 0 <= args.foxglove <= 65535 - (
            len(args.namespaces) - 1 if args.foxglove and args.namespaces else 0):
        p.error(f"--foxglove {args.foxglove}: a port must be within 0..65535 (0: a free one)"
                + (", for each loop (PORT + k)" if args.namespaces else ""))
    if args.namespaces is not None and len(args.namespaces) > 1:
        from ewh_control.launch.loops import available_memory_mb, loop_limit

        processes = 1 + len(NODES) + args.record + (args.foxglove is not None)  # the launcher's own too
        limit, why = loop_limit(processes, args.one_process, available_memory_mb())
        if len(args.namespaces) > limit:
            p.error(f"{len(args.namespaces)} loops: this machine holds at most {limit} side by side: {why}")
    if args.namespaces is not None:
        if args.namespace != "/":
            p.error("give --namespace or --namespaces/--loops, not both")
        if len(set(args.namespaces)) < len(args.namespaces):
            p.error(f"--namespaces: each loop needs its own namespace, got {' '.join(args.namespaces)}")
        if len(args.namespaces) == 1:
            args.namespace = args.namespaces[0]
    if is_household_file(args.house):  # the nodes may run elsewhere: give them the whole path
        args.house = str(Path(args.house).expanduser().resolve())
    return args


def house_label(house: str) -> str:
    """The house as run folders name it: a file by its stem, not its path."""
    return Path(house).stem if is_household_file(house) else house


def setup_environment(args) -> None:
    """DDS stays on this machine unless the user says otherwise; --domain-id wins."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if args.domain_id is not None:
        os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.namespaces is not None and len(args.namespaces) > 1:
        from ewh_control.launch.loops import run_loops

        return run_loops(sys.argv[1:] if argv is None else list(argv), args.namespaces, args.json,
                         args.foxglove)
    file_params, overrides = {}, {}
    try:
        if args.params_file is not None:
            file_params = params_file.launcher_params(args.params_file)
            args = parse_args(argv, params_file.launcher_defaults(file_params))
            file_params = declared_file_params(args, file_params)
            overrides = params_file.scenario_overrides(file_params)
        args.node_params = file_params
        setup_environment(args)
        params = {**params_file.fields_of(controller_class(args.controller), file_params.get("agent", {})),
                  **typed_controller_params(args.controller, args.param)}
        scenario = make_scenario(args.house, days=args.days, first_day=args.first_day, seed=args.seed,
                                 gap_policy=args.gap_policy, controller=args.controller,
                                 controller_params=params, **overrides)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # before any node started: nothing to stop or summarize
        print("interrupted before the run started", file=sys.stderr)
        return INTERRUPTED
    return simulate(scenario, args, house_label(args.house))


def declared_file_params(args, file_params: dict[str, dict]) -> dict[str, dict]:
    """The file's parameters of each node that the node declares with the options' controller;
    a value its node takes with neither that nor the file's own controller, or under `/**` one
    no node takes, or a value its node refuses (a wrong type), is a ParamsFileError naming the
    file, the node and the parameter."""
    from importlib import import_module

    from msg_schemas.rosnode import declared_parameters

    taken, allowed = {}, {}
    for node, (module, cls) in NODES.items():
        values = file_params[node]
        variants = [values] + ([{**values, "controller": args.controller}] if node == "agent" else [])
        try:
            names = [declared_parameters(getattr(import_module(module), cls), v) for v in variants]
        except ValueError as err:
            raise params_file.ParamsFileError(f"{args.params_file}: node "
                                              f"{params_file.NODE_NAMES[node]}: {err}") from None
        taken[node], allowed[node] = names[-1], set().union(*names)
    params_file.check_declared(args.params_file, allowed)
    return {node: {k: v for k, v in values.items() if k in taken[node]} for node, values in file_params.items()}


def simulate(scenario: Scenario, args, house_label: str, nodes: dict = NODES,
             playback_params: dict | None = None) -> int:
    """Run, record (unless args.record is false) and summarize one scenario; exit status.

    `nodes` and `playback_params` let a caller swap the household playback for another node.
    """
    timeout = args.timeout
    namespace = getattr(args, "namespace", "/")
    days = scenario.n_steps * scenario.house.step_s / 86400.0
    try:
        folder = (run_folder(args.runs_dir, house_label, scenario.controller, days, namespace)
                  if args.record else None)
    except OSError as err:
        print(f"error: cannot create a run folder in {args.runs_dir}: {err.strerror}", file=sys.stderr)
        return 1
    mcap = folder / f"{folder.name}_0.mcap" if folder else None
    if folder:
        print(f"recording to {folder}/", flush=True)
    params = node_parameters(scenario, args, mcap)
    for name, extra in getattr(args, "node_params", {}).items():   # --params-file, under the options
        if name in params:
            params[name] = {**extra, **params[name]}
    if getattr(args, "foxglove", None) is not None:
        nodes = {**nodes, "foxglove": FOXGLOVE}
        params["foxglove"] = {"port": args.foxglove}
        params["plant"]["min_power_subscribers"] += 1   # the run starts once the server is up
    if playback_params is not None:
        params["playback"] = playback_params
    from msg_schemas.rosnode import stop_on_signals

    interrupted = False
    with stop_on_signals() as stop:
        try:
            result = run_ros(scenario, params, args.one_process, timeout, args.log_level, nodes,
                             stop=stop, progress=getattr(args, "progress", False), namespace=namespace)
        except RunInterrupted as partial:
            result, interrupted = (partial.trace, None, partial.wall_s), True
    if result is None:
        if folder:
            discard_if_empty(folder)
        return 1
    trace, tariff_last, wall_s = result
    if interrupted:
        print(f"interrupted after {len(trace)} of {scenario.n_steps} steps"
              + ("; the summary covers those steps" if len(trace) else ""))
        if not len(trace):
            if folder:
                print(f"recorded to {folder}/")
            return INTERRUPTED
    meter = meter_trace(trace, scenario.tariff, scenario.house.step_s)
    summary = summarize(trace, meter, scenario.band, scenario.house.step_s)
    summary.update(steps_per_s=len(trace) / wall_s if wall_s > 0 else 0.0, wall_s=wall_s,
                   mode="one process" if args.one_process else "separate processes", namespace=namespace,
                   interrupted=interrupted, steps_planned=scenario.n_steps)
    if tariff_last is not None:
        summary["tariff_monitor"] = {"bill_eur": tariff_last["bill_eur"], "mmp_kw": tariff_last["mmp_kw"]}
    if namespace != "/":
        print(f"loop in namespace {namespace}:")
    print(format_summary(summary))
    agrees = True
    if tariff_last is None:
        print("tariff monitor check skipped: the run was interrupted before its last step")
    else:
        agrees = (tariff_last["bill_eur"] == summary["bill_eur"]["total_eur"]
                  and tariff_last["mmp_kw"] == summary["mmp_kw"])
        print("tariff monitor agrees with the recorded trace" if agrees else
              f"WARNING: tariff monitor says bill {tariff_last['bill_eur']}, MMP {tariff_last['mmp_kw']}")
    complete = True
    if folder:
        complete = check_recording(folder, len(trace) if interrupted else scenario.n_steps,
                                   summary["backup_steps"], namespace)
        summary["recording"] = str(mcap)
    for path in ([folder / "summary.json"] if folder else []) + ([args.json] if args.json else []):
        try:
            write_json_atomically(path, summary)
        except OSError as err:  # a full disk: no half file is left (atomic write)
            print(f"error: cannot write {path}: {err.strerror}", file=sys.stderr)
            return 1
    if folder:
        print(f"recorded to {folder}/")
    if interrupted:
        return INTERRUPTED
    undecided = undecided_steps(summary)
    if undecided:
        print(f"WARNING: not the run the data and the agent make: {undecided}")
    return 0 if agrees and complete and not undecided else 1


def discard_if_empty(folder: Path) -> None:
    """Remove the run folder of a run that failed before anything was recorded (only the
    recorder's two files, the recording empty), so a failed start leaves no empty run behind; a
    recording with messages, or one without its metadata (a killed recorder's), stays."""
    from ewh_control.recording.bag import METADATA_FILE, RecordingError, read_metadata

    files = {p.name for p in folder.iterdir()}
    try:
        empty = not files or (files <= {METADATA_FILE, f"{folder.name}_0.mcap"}
                              and read_metadata(folder)["message_count"] == 0)
    except (RecordingError, KeyError):
        return
    if empty:
        for name in files:
            (folder / name).unlink()
        folder.rmdir()
        print(f"nothing was recorded: {folder}/ removed", file=sys.stderr)


def check_recording(folder: Path, n_steps: int, backup_steps: int = 0, namespace: str = "/") -> bool:
    """Compare the recorded steps per topic with the steps that ran; print any difference.

    The contract delivers every message, /clock's ticks included: each topic holds every step
    (distinct stamps), /ewh/command all but the `backup_steps` the plant's backup decided; more
    messages than steps are steps published again. The recording names topics in `namespace`.
    """
    from ewh_control.recording.bag import RecordingError, read_metadata
    from ewh_control.recording.bag_reader import contract_name, recorded_steps
    from msg_schemas.contract import EWH_COMMAND

    try:
        info = read_metadata(folder)
        steps = recorded_steps(folder / info["relative_file_paths"][0], namespace)
    except RecordingError as err:
        print(f"WARNING: {err}")
        return False
    ok = True
    for entry in info["topics_with_message_count"]:
        topic, count = entry["topic_metadata"]["name"], entry["message_count"]
        contract = (contract_name(topic) or ("", topic))[1]
        expected = n_steps - (backup_steps if contract == EWH_COMMAND.topic else 0)
        distinct = len(steps.get(contract, ()))
        if distinct < expected:
            print(f"WARNING: recording has {distinct} of the run's {expected} steps on {topic}")
            ok = False
        elif count > distinct:
            print(f"recording: {topic} has {count - distinct} message(s) more than its {distinct} "
                  "steps (steps published again)")
    if ok:
        print(f"recording complete: {info['message_count']} messages, every topic has all "
              f"{n_steps} steps")
    return ok


if __name__ == "__main__":
    sys.exit(main())
