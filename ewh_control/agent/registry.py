"""The controllers by name: what the agent node, the launcher and the in-process loop can run.

Each is a frozen dataclass whose fields are its ROS parameters and whose `act(Observation)`
proposes u; `ewh_control.control.decision.decide` puts the backup H (Eq. 10) on top.

Names resolve lazily: a thermostat's agent never imports torch (the PPO actor) nor scipy and the
planner (MPC), so it starts fast and runs where those are not installed.
"""

from __future__ import annotations

import dataclasses
import importlib

from ewh_sim.comfort import ComfortBand
from ewh_sim.tank import TankParams

# name (the `controller` ROS parameter) -> "module:class"
CONTROLLERS = {
    "hc": "ewh_control.control.rules:HysteresisController",
    "rbc": "ewh_control.control.rules:RuleBasedController",
    "ppo": "ewh_control.learning.policy:PPOController",
    "mpc": "ewh_control.planning.mpc:MPCController",
}


def controller_class(name: str):
    """The controller class behind a ROS-parameter name, imported on first use."""
    try:
        module, cls = CONTROLLERS[name].split(":")
    except KeyError:
        raise ValueError(
            f"parameter controller: unknown controller {name!r}, choose one of {sorted(CONTROLLERS)}"
        ) from None
    return getattr(importlib.import_module(module), cls)


def plant_fields(cls, band: ComfortBand | None = None, tank: TankParams | None = None) -> dict:
    """The run's own comfort band and tank for a controller that plans with them (fields `band`,
    `tank`: mpc), so it never holds a copy that could differ from the agent's and the plant's."""
    names = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in (("band", band), ("tank", tank)) if k in names and v is not None}


def make_controller(name: str, band: ComfortBand | None = None, tank: TankParams | None = None, **params):
    """Build a controller by name; `params` are its dataclass fields (e.g. t_rbc_h for rbc);
    `band` and `tank` go to the controllers that plan with them (plant_fields)."""
    cls = controller_class(name)
    return cls(**params, **plant_fields(cls, band, tank))
