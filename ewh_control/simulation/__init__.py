"""The closed loop in one process, without ROS (`in_process`): the nodes' own calls, in order.

The names below were `ewh_control.simulation`'s before it became a room; they stay importable
from here. A run's trace and summary live in `ewh_control.scoring.summary`.
"""

from ewh_control.scoring.summary import (  # noqa: F401
    Trace,
    format_summary,
    meter_trace,
    summarize,
    summarize_arrays,
    undecided_steps,
)
from ewh_control.simulation.in_process import RunResult, Scenario, make_scenario, run_in_process  # noqa: F401
