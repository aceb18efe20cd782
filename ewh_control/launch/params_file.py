"""ROS 2 parameter files (`--ros-args --params-file FILE`) as the launcher reads them (pure).

The shipped files are in config/ (installed to share/ewh_control/config): `simulation.yaml`
for the closed loop, `real_heater.yaml` for the nodes on a real heater. Format, as rcl reads it:

    /**:                        # every node
      ros__parameters: {t_min_c: 45.0, t_max_c: 55.0}
    /**/ewh_agent:              # one node, by its ROS node name, in any namespace
      ros__parameters: {controller: rbc, t_rbc_h: 12}

A plain `ewh_agent:` section is read by rcl as /ewh_agent, the node in the root namespace only;
the shipped files use `/**/NAME` so they apply to a namespaced heater (`-r __ns:=/heater2`) too.

The launcher gives each node the file's parameters (`/**` first, then the node's own section)
under its own: the options it derives from the command line (house, days, controller, ...) win,
and the file's controller, house, seed and plant timeout become those options' defaults.
"""

from __future__ import annotations

from msg_schemas.params import WILDCARD, ParamsFileError, nearest, sections

# launcher node (ewh_control.launch.single.NODES) -> ROS node name, the key of its section in a file
NODE_NAMES = {"plant": "ewh_plant", "playback": "household_playback", "agent": "ewh_agent",
              "tariff_monitor": "tariff_monitor"}


def load(path) -> dict[str, dict]:
    """ROS node name (or `/**`) -> its parameters, from a ROS 2 parameter file."""
    return {node if node == WILDCARD else node.removeprefix(WILDCARD + "/").lstrip("/"): params
            for node, params in sections(path).items()}


def launcher_params(path) -> dict[str, dict]:
    """Launcher node name -> the file's parameters for it (`/**` merged under its own section);
    a section for a node the launcher does not start is refused, so a typo does not go unseen."""
    found = load(path)
    unknown = sorted(set(found) - set(NODE_NAMES.values()) - {WILDCARD})
    if unknown:
        raise ParamsFileError(f"{path}: no node {unknown} in the simulation; its nodes are "
                              f"{sorted(NODE_NAMES.values())} (or {WILDCARD} for all)")
    common = found.get(WILDCARD, {})
    return {node: {**common, **found.get(ros_name, {})} for node, ros_name in NODE_NAMES.items()}


def check_declared(path, declared: dict[str, set]) -> None:
    """Refuse a value of the file that is no parameter of its node (`declared`: launcher node ->
    the names it declares with these values), or under `/**` of none of them; one line each,
    naming the file, the node and the nearest parameter name."""
    found = load(path)
    problems = [f"{path}: {ros_name}: {name} is not a parameter of node {ros_name}"
                f"{nearest(name, declared[node])}"
                for node, ros_name in NODE_NAMES.items() for name in found.get(ros_name, {})
                if name not in declared[node]]
    every = set().union(*declared.values())
    problems += [f"{path}: {WILDCARD}: {name} is a parameter of none of the nodes "
                 f"{', '.join(NODE_NAMES.values())}{nearest(name, every)}"
                 for name in found.get(WILDCARD, {}) if name not in every]
    if problems:
        raise ParamsFileError("; ".join(problems))


def launcher_defaults(params: dict[str, dict]) -> dict:
    """The launcher options a file sets (as argparse defaults: the command line still wins)."""
    sources = {"controller": ("agent", "controller"), "house": ("playback", "house"),
               "seed": ("playback", "seed"), "step_timeout": ("plant", "timeout_s")}
    return {option: params[node][name] for option, (node, name) in sources.items() if name in params[node]}


def fields_of(cls, values: dict) -> dict:
    """The entries of `values` that are fields of the dataclass `cls`."""
    names = set(cls.__dataclass_fields__)
    return {k: v for k, v in values.items() if k in names}


def scenario_overrides(params: dict[str, dict]) -> dict:
    """Scenario fields (tank, comfort band, tariff, initial temperature) the file sets, so the
    launcher's own summary meters the run with the parameters the nodes got."""
    from ewh_sim.comfort import ComfortBand
    from ewh_sim.tank import TankParams
    from tariff_monitor.tariff import TariffParams

    plant, agent = params["plant"], params["agent"]
    band_plant, band_agent = fields_of(ComfortBand, plant), fields_of(ComfortBand, agent)
    if band_plant != band_agent:
        raise ParamsFileError(f"the comfort band differs between {NODE_NAMES['plant']} {band_plant} and "
                              f"{NODE_NAMES['agent']} {band_agent}: set it once, under {WILDCARD}")
    out = {}
    for key, cls, values in (("tank", TankParams, plant), ("band", ComfortBand, agent),
                             ("tariff", TariffParams, params["tariff_monitor"])):
        if fields_of(cls, values):
            out[key] = cls(**fields_of(cls, values))
    if "t_init_c" in plant:
        out["t_init_c"] = float(plant["t_init_c"])
    return out
