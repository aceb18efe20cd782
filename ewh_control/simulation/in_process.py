"""The closed loop without ROS: the same step, policy and tariff calls the nodes make, in order.

Per step k (semantics in msg_schemas.contract): read the tank at t_k, the household inputs of
step k, decide (policy + backup, Eq. 10, by the agent node's own AgentCore), step the plant with
that command and the step's draw, hand the step's element power to a learning controller (as the
agent node does from /ewh/power), meter the step (Eq. 5, 6, 1-3). The ROS loop runs exactly these
calls spread over four nodes; the equivalence test compares the two step for step.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, fields

import numpy as np

from ewh_control.agent.core import AgentCore
from ewh_control.agent.registry import make_controller
from ewh_control.control.decision import Observation
from ewh_control.scoring.summary import Trace
from ewh_sim.comfort import ComfortBand
from ewh_sim.forecast import house_forecast_features
from ewh_sim.household import HouseholdData
from ewh_sim.importer import load_house
from ewh_sim.plant import Plant
from ewh_sim.tank import TankParams
from msg_schemas.contract import DecidedBy
from tariff_monitor.tariff import TariffMeter, TariffParams

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class Scenario:
    """Everything that defines a run: data window, controller, plant, comfort band and tariff."""

    house: HouseholdData
    controller: str = "hc"
    controller_params: dict = field(default_factory=dict)
    tank: TankParams = TankParams()
    band: ComfortBand = ComfortBand()
    tariff: TariffParams = TariffParams()
    t_init_c: float = 50.0
    # PV forecast features per step (Eq. 8-9); by default the perfect forecast of `house` itself
    forecast: tuple[np.ndarray, np.ndarray] | None = None

    def __post_init__(self) -> None:
        make_controller(self.controller, self.band, self.tank, **self.controller_params)  # fail now, not in a node
        if self.forecast is None:
            object.__setattr__(self, "forecast", house_forecast_features(self.house))

    @property
    def n_steps(self) -> int:
        return len(self.house)


def make_scenario(house: str = "default", days: float = 365, first_day: float = 0,
                  seed: int = 0, gap_policy: str = "refuse", **kwargs) -> Scenario:
    """A scenario on `days` days of a house (built-in name or data file) from `first_day` on;
    days=0 takes all the data from there. More days than the data hold is a ValueError that
    says how many there are."""
    if not (math.isfinite(days) and days >= 0 and math.isfinite(first_day) and first_day >= 0):
        raise ValueError(f"days and first_day must be >= 0, got {days!r} and {first_day!r}")
    data = load_house(house, days=0, seed=seed, gap_policy=gap_policy)
    steps_per_day = round(86400 / data.step_s)
    first = int(round(first_day * steps_per_day))
    n = len(data) - first if days == 0 else int(round(days * steps_per_day))
    if first >= len(data):
        raise ValueError(f"{house}: first_day {first_day:g} is beyond the data, which have "
                         f"{len(data) / steps_per_day:.2f} days")
    if n < 1:
        raise ValueError(f"days must cover at least one step, got {days}")
    if first + n > len(data):
        have = (len(data) - first) / steps_per_day
        whole = math.floor(have + 1e-9)
        where = f" from day {first_day:g} on" if first else ""
        use = f"use --days {whole}, or 0 for all of it" if whole >= 1 else "use --days 0 (all of it)"
        raise ValueError(f"{house}: the data have {have:.2f} days{where}; {use}")
    if days:  # whole days, as the playback node loads them, so both compute the same forecast
        data = data.window(0, min(len(data), math.ceil((first + n) / steps_per_day) * steps_per_day))
    f_e, f_p_w = house_forecast_features(data)
    return Scenario(house=data.window(first, n), forecast=(f_e[first:first + n], f_p_w[first:first + n]),
                    **kwargs)


# run_in_process's row of one step: every Trace field once
_ROW = ("stamp_s", "pv_w", "load_w", "draw_l", "f_e", "f_p_w", "t_top_c", "t_bottom_c", "t_backup_c",
        "t_mean_c", "u", "u_policy", "fallback", "p_ewh_w", "t_outlet_c", "cutout", "u_applied",
        "decided_by")
assert sorted(_ROW) == sorted(f.name for f in fields(Trace)), "_ROW must name every Trace field"


@dataclass
class RunResult:
    scenario: Scenario
    trace: Trace
    meter: TariffMeter = field(repr=False)
    controller: object = field(default=None, repr=False)  # as the run left it (e.g. what it learned)


def run_in_process(scenario: Scenario) -> RunResult:
    """Run the closed loop in this process with the nodes' own core calls."""
    house = scenario.house
    controller = make_controller(scenario.controller, scenario.band, scenario.tank, **scenario.controller_params)
    plant = Plant(scenario.tank, t_init_c=scenario.t_init_c)
    meter = TariffMeter(scenario.tariff, step_s=house.step_s)
    agent = AgentCore(controller, scenario.band, _LOG)  # the agent node's own decision core
    observe_power = getattr(controller, "observe_power", None)  # online learning (Eq. 4 reward)
    # the inputs as Python floats once, not a numpy scalar per step and field
    series = zip(house.pv_w.tolist(), house.load_w.tolist(), house.draw_l.tolist(),
                 np.asarray(scenario.forecast[0]).tolist(), np.asarray(scenario.forecast[1]).tolist())
    agent_decided = float(DecidedBy.AGENT)
    rows = []  # per step, the values of _ROW's fields
    for k, (pv_w, load_w, draw_l, f_e, f_p_w) in enumerate(series):
        stamp = house.start_s + k * house.step_s  # HouseholdData.stamp_s
        state = plant.readings(stamp)
        inputs = {"stamp_s": stamp, "pv_w": pv_w, "load_w": load_w, "draw_l": draw_l, "f_e": f_e,
                  "f_p_w": f_p_w}
        command = agent.act(Observation.from_records(state, inputs, agent.u_prev))
        u = command["u"]
        power = plant.step(stamp, u, draw_l)
        if observe_power is not None:
            observe_power(stamp, power["p_ewh_w"])
        meter.add(stamp, power["p_ewh_w"], load_w, pv_w)
        rows.append((stamp, pv_w, load_w, draw_l, f_e, f_p_w, state["t_top_c"], state["t_bottom_c"],
                     state["t_backup_c"], state["t_mean_c"], u, command["u_policy"],
                     command["fallback"], power["p_ewh_w"], power["t_outlet_c"], power["cutout"],
                     u, agent_decided))
    columns = np.array(rows, dtype=np.float64).reshape(len(rows), len(_ROW)).T.copy()
    trace = Trace(**dict(zip(_ROW, columns)))
    return RunResult(scenario, trace, meter, controller)
