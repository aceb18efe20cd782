"""The controllers by name: what the agent node, the launcher and the in-process loop can run.

Each is a frozen dataclass whose fields are its ROS parameters and whose `act(Observation)`
proposes u; `ewh_control.control.decision.decide` puts the backup H (Eq. 10) on top.
"""

from __future__ import annotations

from ewh_control.control.rules import HysteresisController, RuleBasedController
from ewh_control.learning.policy import PPOController
from ewh_control.planning.mpc import MPCController

CONTROLLERS = {c.name: c for c in (HysteresisController, RuleBasedController, PPOController, MPCController)}


def controller_class(name: str):
    """The controller class behind a ROS-parameter name."""
    try:
        return CONTROLLERS[name]
    except KeyError:
        raise ValueError(
            f"parameter controller: unknown controller {name!r}, choose one of {sorted(CONTROLLERS)}"
        ) from None


def make_controller(name: str, **params):
    """Build a controller by name; `params` are its dataclass fields (e.g. t_rbc_h for rbc)."""
    return controller_class(name)(**params)
