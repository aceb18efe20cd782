"""The shipped ROS 2 parameter files (config/) and the launch file (launch/simulation.launch.py).

- Every parameter a file names is one its node declares, and rclpy's own `--ros-args
  --params-file` loading hands it to the node (an undeclared name would be silently ignored).
- simulation.yaml holds the code's defaults (dataclasses, node declarations, launcher options).
- The launcher's --params-file runs the closed loop with the file's values (the options win).
- `launch` is not installable here, so the launch file is read as source (AST): the executables,
  node names, arguments and parameter file it names exist and are the launcher's.
"""

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from ewh_control.launch import params_file
from ewh_control.launch import single as launch
from ewh_control.simulation.in_process import make_scenario, run_in_process

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
LAUNCH_FILE = ROOT / "launch" / "simulation.launch.py"
# ROS node name -> (module, class); the node's name in a file is its key
NODE_CLASSES = {
    "ewh_plant": ("ewh_sim.plant_node", "PlantNode"),
    "household_playback": ("ewh_sim.playback_node", "PlaybackNode"),
    "ewh_agent": ("ewh_control.agent.node", "AgentNode"),
    "tariff_monitor": ("tariff_monitor.monitor_node", "TariffMonitorNode"),
    "ewh_mqtt_bridge": ("ewh_control.hardware.mqtt_bridge", "MqttBridgeNode"),
    "p1_reader": ("ewh_control.hardware.p1_reader", "P1ReaderNode"),
}


def node_name_in_source(module: str) -> str:
    """The name a node module passes to Node.__init__ (read from its source)."""
    path = ROOT / (module.replace(".", "/") + ".py")
    for node in ast.walk(ast.parse(path.read_text())):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "__init__"
                and node.args and isinstance(node.args[0], ast.Constant)):
            return node.args[0].value
    raise AssertionError(f"no node name in {path}")


def test_node_names_are_the_nodes_own():
    for name, (module, _) in NODE_CLASSES.items():
        assert node_name_in_source(module) == name
    for key, name in params_file.NODE_NAMES.items():
        assert NODE_CLASSES[name][0] == launch.NODES[key][0]
    assert set(params_file.NODE_NAMES) == set(launch.NODES)


def overrides_for(name: str, tmp_path: Path) -> list:
    """What must differ from a shipped file in a test: no real broker, meter, or system path."""
    from rclpy.parameter import Parameter

    if name == "ewh_mqtt_bridge":
        data = yaml.safe_load((ROOT / "ewh_control/hardware/config/shelly_plus_1pm.yaml").read_text())
        data["broker"] = {"host": "127.0.0.1", "port": 9, "reconnect_min_s": 5.0}   # nothing listens
        (tmp_path / "heater.yaml").write_text(yaml.safe_dump(data))
        return [Parameter("config", value=str(tmp_path / "heater.yaml"))]
    if name == "p1_reader":
        return [Parameter("source", value="tcp://127.0.0.1:9")]
    if name == "ewh_agent":
        return [Parameter("state_file", value=str(tmp_path / "agent.state"))]
    if name == "household_playback":
        return [Parameter("days", value=1)]
    return []


@pytest.mark.parametrize("file, namespace", [("simulation.yaml", "/"), ("real_heater.yaml", "/heater2")])
def test_rclpy_loads_every_parameter_of_the_shipped_files(ros_domain, tmp_path, file, namespace):
    """In the root namespace and in another (the sections are `/**/NODE`: any namespace)."""
    from importlib import import_module

    import rclpy

    path = CONFIG / file
    sections = params_file.load(path)
    common = sections.pop(params_file.WILDCARD, {})
    assert sections and set(sections) <= set(NODE_CLASSES), sections.keys()
    context = rclpy.Context()
    rclpy.init(args=["test", "--ros-args", "-r", f"__ns:={namespace}", "--params-file", str(path)],
               context=context)
    declared_somewhere = set()
    try:
        for name, values in sections.items():
            module, cls = NODE_CLASSES[name]
            node = getattr(import_module(module), cls)(context=context,
                                                       parameter_overrides=overrides_for(name, tmp_path))
            try:
                from msg_schemas.params import undeclared

                assert undeclared(node.get_fully_qualified_name(), node.list_parameters([], 0).names,
                                  ["--ros-args", "--params-file", str(path)]) == []
                overridden = {p.name for p in overrides_for(name, tmp_path)}
                for key, value in values.items():
                    assert node.has_parameter(key), f"{file}: {name}.{key} is not a parameter of the node"
                    if key not in overridden:
                        assert node.get_parameter(key).value == value, (file, name, key)
                declared_somewhere |= {k for k in common if node.has_parameter(k)}
                for key in common:
                    if node.has_parameter(key):
                        assert node.get_parameter(key).value == common[key], (file, name, key)
            finally:
                node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    assert declared_somewhere == set(common), f"{file}: /** names {set(common) - declared_somewhere} nowhere declared"


def code_default(node: str, key: str):
    """The default the code gives `key` of launcher node `node`: launcher option, node
    declaration or core dataclass."""
    from ewh_sim.comfort import ComfortBand
    from ewh_sim.tank import TankParams
    from tariff_monitor.tariff import TariffParams

    args = launch.parse_args([])
    launcher = {("agent", "controller"): args.controller, ("playback", "house"): args.house,
                ("playback", "seed"): args.seed, ("plant", "timeout_s"): args.step_timeout,
                ("plant", "t_init_c"): make_scenario(days=1).t_init_c}
    if (node, key) in launcher:
        return launcher[node, key]
    if key == "max_retries":
        return -1  # the plant node's declaration: checked against the node below
    classes = {"plant": (TankParams, ComfortBand), "agent": (ComfortBand,), "tariff_monitor": (TariffParams,)}
    for cls in classes.get(node, ()):
        if key in cls.__dataclass_fields__:
            return cls.__dataclass_fields__[key].default
    raise AssertionError(f"simulation.yaml: {node}.{key} has no default in the code")


def test_simulation_file_holds_the_code_defaults(ros_domain):
    import rclpy

    from ewh_sim.plant_node import PlantNode

    per_node = params_file.launcher_params(CONFIG / "simulation.yaml")
    for node, values in per_node.items():
        for key, value in values.items():
            if node in ("playback", "tariff_monitor") and key in ("t_min_c", "t_max_c"):
                continue   # /** reaches every node; these two do not declare the band
            assert value == code_default(node, key), (node, key, value)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        plant = PlantNode(context=context)
        assert plant.get_parameter("max_retries").value == per_node["plant"]["max_retries"]
        plant.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_launcher_runs_with_a_parameter_file_and_its_options_win(ros_domain, tmp_path):
    data = yaml.safe_load((CONFIG / "simulation.yaml").read_text())
    data["/**/ewh_agent"]["ros__parameters"].update(controller="rbc", t_rbc_h=11.0)
    data["/**/ewh_plant"]["ros__parameters"].update(volume_l=150.0, t_init_c=48.0)
    data["/**/tariff_monitor"]["ros__parameters"]["energy_price_eur_per_kwh"] = 0.3
    data["/**"]["ros__parameters"]["t_max_c"] = 54.0
    custom = tmp_path / "custom.yaml"
    custom.write_text(yaml.safe_dump(data))

    def run(*options):
        out = tmp_path / f"summary{len(list(tmp_path.glob('summary*')))}.json"
        proc = subprocess.run([sys.executable, "-m", "ewh_control.launch.single", "--days", "1", "--no-record",
                               "--one-process", "--params-file", str(custom), "--json", str(out), *options],
                              capture_output=True, text=True, timeout=300, cwd=ROOT)
        assert proc.returncode == 0, proc.stdout + proc.stderr   # 0: the tariff monitor agrees
        return json.loads(out.read_text())

    from ewh_sim.comfort import ComfortBand
    from ewh_sim.tank import TankParams
    from tariff_monitor.tariff import TariffParams

    def expected(controller, **controller_params):
        return run_in_process(make_scenario(
            days=1, controller=controller, controller_params=controller_params,
            tank=TankParams(volume_l=150.0), band=ComfortBand(t_max_c=54.0),
            tariff=TariffParams(energy_price_eur_per_kwh=0.3), t_init_c=48.0))

    for summary, reference in ((run(), expected("rbc", t_rbc_h=11.0)),
                               (run("--controller", "hc"), expected("hc"))):   # the option wins
        np.testing.assert_allclose(summary["ewh_kwh"], float(np.nansum(reference.trace.p_ewh_w)) * 0.25 / 1000)
        assert summary["bill_eur"]["total_eur"] == reference.meter.bill().total_eur


def test_launcher_refuses_a_bad_parameter_file(tmp_path):
    """One line, exit 2, naming the file, the node and the parameter (with the nearest name for
    a misspelt one); a misspelt name used to be ignored and a wrong type a TypeError traceback."""
    bad = tmp_path / "bad.yaml"
    for text, named in (("ewh_agnet:\n  ros__parameters: {controller: hc}\n", ["ewh_agnet"]),
                        ("ewh_agent: {controller: hc}\n", ["ros__parameters"]),
                        ("/**:\n  ros__parameters: {t_min_c: 60.0}\n", ["t_min_c"]),
                        ("/**/ewh_agent:\n  ros__parameters: {controller: rbc, t_rbc: 12.0}\n",
                         ["ewh_agent: t_rbc is not a parameter of node ewh_agent (did you mean t_rbc_h?)"]),
                        ("/**:\n  ros__parameters: {t_minn_c: 40.0}\n",
                         ["/**: t_minn_c is a parameter of none of the nodes", "(did you mean t_min_c?)"]),
                        ("/**:\n  ros__parameters: {t_min_c: warm}\n",
                         ["node ewh_plant: parameter t_min_c must be of type float, got 'warm'"])):
        bad.write_text(text)
        out = subprocess.run([sys.executable, "-m", "ewh_control.launch.single", "--days", "1", "--no-record",
                              "--params-file", str(bad)], capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
        assert len(out.stderr.strip().splitlines()) == 1 and str(bad) in out.stderr, out.stderr
        for words in named:
            assert words in out.stderr, out.stderr


def test_a_node_refuses_what_it_does_not_declare_and_an_unreadable_file_in_one_line(ros_domain, tmp_path):
    """`NODE --ros-args --params-file FILE` (or -p): a name the node does not declare, in its own
    section or a file for it alone, is refused with the nearest name; a missing or malformed
    file is one line too (rcl's was an RCLError traceback). Each exits 2."""
    files = {"typo.yaml": "/**/ewh_agent:\n  ros__parameters: {controller: rbc, t_rbc: 12.0}\n",
             "alone.yaml": "/**:\n  ros__parameters: {t_minn_c: 40.0}\n",
             "malformed.yaml": "/**/ewh_agent:\n  ros__parameters: [1\n"}
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    cases = [("ewh_control.agent.node", ["--params-file", "typo.yaml"],
              "typo.yaml: /**/ewh_agent: t_rbc is not a parameter of node /ewh_agent (did you mean t_rbc_h?)"),
             ("ewh_control.agent.node", ["--params-file", "alone.yaml"],
              "alone.yaml: /**: t_minn_c is not a parameter of node /ewh_agent (did you mean t_min_c?)"),
             ("ewh_control.agent.node", ["-p", "t_minn_c:=40.0"],
              "-p t_minn_c: not a parameter of node /ewh_agent (did you mean t_min_c?)"),
             ("ewh_sim.playback_node", ["--params-file", "missing.yaml"],
              "missing.yaml: cannot read the parameter file: No such file or directory"),
             ("ewh_sim.playback_node", ["--params-file", "malformed.yaml"],
              "malformed.yaml: not valid YAML at line 3, column 1: ")]
    for module, args, says in cases:
        out = subprocess.run([sys.executable, "-m", module, "--ros-args", *args], cwd=tmp_path, timeout=120,
                             capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
        assert out.returncode == 2 and out.stderr.strip().splitlines() == [out.stderr.strip()], out.stderr
        assert out.stderr.startswith("error: ") and says in out.stderr, out.stderr


def test_which_sections_apply_to_a_node_and_what_a_file_for_several_may_hold(tmp_path):
    """rcl's node name patterns; `/**` of a file for several nodes may hold another node's
    parameter (the playback declares no comfort band), of a file for one node it may not."""
    from msg_schemas.params import matches, undeclared

    for pattern, fqn, applies in (("/**", "/heater2/ewh_agent", True), ("/**/ewh_agent", "/ewh_agent", True),
                                  ("/**/ewh_agent", "/heater2/ewh_agent", True), ("ewh_agent", "/ewh_agent", True),
                                  ("ewh_agent", "/heater2/ewh_agent", False),
                                  ("/*/ewh_agent", "/heater2/ewh_agent", True),
                                  ("/*/ewh_agent", "/ewh_agent", False), ("/**/ewh_plant", "/ewh_agent", False)):
        assert matches(pattern, fqn) is applies, (pattern, fqn)
    playback = {"house", "days", "seed", "gap_policy", "timezone", "use_sim_time"}
    assert undeclared("/household_playback", playback, ["--ros-args", "-p", "ewh_agent:t_rbc_h:=3", "-p",
                                                         "household_playback:sed:=1"]) == [
        "-p household_playback:sed: not a parameter of node /household_playback (did you mean seed?)"]
    shipped = ["--ros-args", "--params-file", str(CONFIG / "simulation.yaml")]
    assert undeclared("/household_playback", playback, shipped) == []
    (tmp_path / "one.yaml").write_text("/**:\n  ros__parameters: {t_min_c: 45.0, seed: 1}\n")
    assert undeclared("/household_playback", playback, ["--ros-args", "--params-file", str(tmp_path / "one.yaml")]) \
        == [f"{tmp_path / 'one.yaml'}: /**: t_min_c is not a parameter of node /household_playback "
            "(--help lists the node's parameters)"]


# --- the ROS 2 launch file, read as source ------------------------------------------------------

def literal(tree: ast.Module, name: str):
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == name for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError(f"{LAUNCH_FILE.name} has no {name}")


def console_scripts() -> dict[str, str]:
    tree = ast.parse((ROOT / "setup.py").read_text())
    setup = next(n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "setup")
    entry = next(k.value for k in setup.keywords if k.arg == "entry_points")
    lines = ast.literal_eval(entry)["console_scripts"]
    return {line.split("=")[0].strip(): line.split("=")[1].strip() for line in lines}


def data_files() -> dict[str, list[str]]:
    """setup.py's data_files (its expression evaluated with PACKAGE, the only name it uses)."""
    tree = ast.parse((ROOT / "setup.py").read_text())
    setup = next(n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "setup")
    value = next(k.value for k in setup.keywords if k.arg == "data_files")
    return dict(eval(ast.unparse(value), {"PACKAGE": literal(tree, "PACKAGE")}))


def test_launch_file_names_what_exists_with_the_launchers_defaults():
    tree = ast.parse(LAUNCH_FILE.read_text())
    scripts, files = console_scripts(), data_files()
    assert literal(tree, "PACKAGE") == "ewh_control"
    assert "launch/simulation.launch.py" in files["share/ewh_control/launch"]
    params = literal(tree, "PARAMS_FILE")
    assert (CONFIG / Path(*params[1:])).is_file() and params[0] == "config"
    assert "/".join(params) in files["share/ewh_control/config"]

    nodes = literal(tree, "NODES")
    assert set(nodes) == set(launch.NODES)
    for key, (executable, name) in nodes.items():
        module = launch.NODES[key][0]
        assert scripts[executable] == f"{module}:main", (executable, scripts.get(executable))
        assert name == node_name_in_source(module) == params_file.NODE_NAMES[key]

    arguments = literal(tree, "ARGUMENTS")
    defaults = vars(launch.parse_args([]))
    for name, option in arguments.items():
        dest = option.lstrip("-").replace("-", "_")
        assert dest in defaults, option                       # a launcher option ...
        sample = "h3" if dest == "namespace" else "3"   # a namespace is a name
        assert str(vars(launch.parse_args([option, sample]))[dest]).lstrip("/").startswith(sample), option
    declared = {}
    for call in ast.walk(tree):
        if isinstance(call, ast.Call) and getattr(call.func, "id", "") == "DeclareLaunchArgument":
            default = next(k.value for k in call.keywords if k.arg == "default_value")
            declared[ast.unparse(call.args[0])] = ast.literal_eval(default)
    # one comprehension declares every ARGUMENTS entry (as `name`), then param and params_file
    assert declared == {"name": "", "'param'": "", "'params_file'": ""}
    # empty defaults: the launcher's own defaults (or the file's) apply, through its parse_args
    source = LAUNCH_FILE.read_text()
    for call in ("launcher.parse_args(argv, params_file.launcher_defaults(file_params))",
                 "launcher.node_parameters(scenario, args)", "params_file.scenario_overrides(file_params)"):
        assert call in source, call
    assert {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)} >= {"Node", "OpaqueFunction"}


def test_launch_file_gives_the_nodes_the_launchers_parameters(monkeypatch):
    """Run the launch file's own function with stand-ins for the `launch` API (not installable
    here): each node gets the parameter file and the parameters the launcher computes."""
    import types

    class LaunchConfiguration:
        values: dict = {}

        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return self.values.get(self.name, "")

    def record(**kwargs):
        return kwargs

    fakes = {"launch": {"LaunchDescription": list}, "launch.actions": {
        "DeclareLaunchArgument": lambda name, **kw: ("argument", name, kw), "OpaqueFunction": record},
        "launch.substitutions": {"LaunchConfiguration": LaunchConfiguration},
        "launch_ros.actions": {"Node": record},
        "ament_index_python.packages": {"get_package_share_directory": lambda package: str(ROOT)}}
    for name, attrs in fakes.items():
        monkeypatch.setitem(sys.modules, name, types.SimpleNamespace(**attrs))
    namespace = {}
    exec(compile(LAUNCH_FILE.read_text(), str(LAUNCH_FILE), "exec"), namespace)
    description = namespace["generate_launch_description"]()
    assert [a[1] for a in description[:-1]] == list(namespace["ARGUMENTS"]) + ["param", "params_file"]

    LaunchConfiguration.values = {"days": "2", "controller": "rbc", "param": "t_rbc_h=12"}
    nodes = description[-1]["function"](None)
    args = launch.parse_args(["--days", "2", "--controller", "rbc", "--no-record"])
    scenario = make_scenario(days=2, controller="rbc", controller_params={"t_rbc_h": 12.0})
    expected = launch.node_parameters(scenario, args)
    expected["plant"]["min_power_subscribers"] -= 1
    assert [n["executable"] for n in nodes] == ["plant", "playback", "agent", "tariff_monitor"]
    for node, key in zip(nodes, launch.NODES):
        assert node["package"] == "ewh_control" and node["name"] == params_file.NODE_NAMES[key]
        assert node["parameters"] == [str(CONFIG / "simulation.yaml"), expected[key]]
        assert node["namespace"] == "/"
    LaunchConfiguration.values = {"namespace": "heater2"}
    assert {n["namespace"] for n in description[-1]["function"](None)} == {"/heater2"}
