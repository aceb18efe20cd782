"""The in-process closed loop, and the rule that the core never imports rclpy."""

import subprocess
import sys

import numpy as np

from ewh_control.simulation import format_summary, make_scenario, meter_trace, run_in_process, summarize

CORE = ["ewh_sim.tank", "ewh_sim.plant", "ewh_sim.household", "tariff_monitor.tariff",
        "ewh_sim.comfort", "ewh_control.controllers", "ewh_control.simulation", "ewh_control.learning.mdp", "msg_schemas.contract",
        "msg_schemas.lockstep"]


def test_core_imports_no_rclpy():
    code = f"import sys; import {', '.join(CORE)}; print('rclpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_two_days_of_hysteresis_control():
    scenario = make_scenario(days=2)
    result = run_in_process(scenario)
    trace = result.trace
    assert len(trace) == 192 and not np.isnan(trace.p_ewh_w).any()
    # the element is on exactly when commanded (no cut-out at 45-55 C)
    np.testing.assert_array_equal(trace.p_ewh_w > 0, trace.u == 1)
    # HC: the element switches on only at T_b <= T_min, off only at T_b >= T_max
    switched_on = (trace.u[1:] == 1) & (trace.u[:-1] == 0)
    switched_off = (trace.u[1:] == 0) & (trace.u[:-1] == 1)
    assert np.all(trace.t_backup_c[1:][switched_on] <= 45.0)
    assert np.all(trace.t_backup_c[1:][switched_off] >= 55.0)
    # metering the recorded trace again gives the live meter's bill
    again = meter_trace(trace, scenario.tariff, 900.0)
    assert again.bill() == result.meter.bill()
    summary = summarize(trace, result.meter, scenario.band, 900.0)
    assert summary["ewh_kwh"] == np.sum(trace.p_ewh_w) * 0.25 / 1000
    assert "MMP" in format_summary(summary)


def test_runs_are_deterministic():
    a = run_in_process(make_scenario(days=1, first_day=100)).trace
    b = run_in_process(make_scenario(days=1, first_day=100)).trace
    np.testing.assert_array_equal(a.t_top_c, b.t_top_c)


def test_launcher_refuses_bad_scenarios_before_starting_nodes(capsys):
    from ewh_control.launch import main
    assert main(["--days", "1", "--controller", "rbc", "--param", "t_rbc_h=30", "--no-record"]) == 2
    assert "t_rbc_h" in capsys.readouterr().err
    assert main(["--days", "1", "--house", "nowhere.csv", "--no-record"]) == 2
    assert "nowhere.csv" in capsys.readouterr().err


def test_launcher_types_controller_params_by_the_controller_fields(capsys):
    from ewh_control.launch import main, typed_controller_params
    typed = typed_controller_params("ppo", [("learn_online", "true"), ("agent", "1"),
                                            ("rated_power_w", "3000"), ("timezone", "UTC")])
    assert typed == {"learn_online": True, "agent": 1, "rated_power_w": 3000.0, "timezone": "UTC"}
    assert type(typed["agent"]) is int and type(typed["rated_power_w"]) is float
    for bad, words in (("learn_online=maybe", "expected true or false"), ("agent=1.5", "expected an integer"),
                       ("t_rbc_h=10", "no such parameter")):
        assert main(["--days", "1", "--controller", "ppo", "--param", bad, "--no-record"]) == 2
        err = capsys.readouterr().err
        assert bad.split("=")[0] in err and words in err


def test_rbc_scenario_runs_with_its_parameter():
    trace = run_in_process(make_scenario(days=1, controller="rbc",
                                         controller_params={"t_rbc_h": 11.0})).trace
    assert trace.u_policy.sum() >= 16          # asks for heat during its 4-h window
