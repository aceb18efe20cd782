"""The in-process closed loop, and the rule that the core never imports rclpy."""

import subprocess
import sys

import numpy as np

from ewh_control.scoring.summary import Trace, format_summary, meter_trace, summarize
from ewh_control.simulation.in_process import Scenario, make_scenario, run_in_process
from ewh_sim.comfort import ComfortBand
from ewh_sim.household import HouseholdData
from tariff_monitor.tariff import TariffParams

CORE = ["ewh_sim.tank", "ewh_sim.plant", "ewh_sim.household", "tariff_monitor.tariff",
        "ewh_sim.comfort", "ewh_control.agent.registry", "ewh_control.agent.core", "ewh_control.simulation",
        "ewh_control.scoring.summary", "ewh_control.learning.mdp", "msg_schemas.contract", "msg_schemas.lockstep"]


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


def _house(draw_l, start_s=1_600_000_200.0) -> HouseholdData:
    n = len(draw_l)
    return HouseholdData("constructed", start_s - start_s % 900, np.zeros(n), np.full(n, 300.0), draw_l)


def test_the_summary_counts_exactly_the_cold_draws_and_the_fallback_steps():
    """Six hand-made steps: only a draw below T_min at the outlet is a comfort violation (not a
    cold tank top without a draw, not a draw at exactly T_min), only one below 40 C counts its
    litres as cold at the tap; only flagged steps are fallbacks."""
    trace = Trace.empty(6)
    trace.stamp_s[:] = 1_600_000_200.0 - 1_600_000_200.0 % 900 + 900.0 * np.arange(6)
    trace.pv_w[:], trace.load_w[:], trace.p_ewh_w[:] = 0.0, 300.0, 0.0
    trace.draw_l[:] = [0.0, 10.0, 10.0, 0.0, 5.0, 5.0]
    trace.t_top_c[:] = [30.0, 50.0, 50.0, 30.0, 50.0, 50.0]      # cold at steps 0 and 3: no draw
    trace.t_outlet_c[:] = [np.nan, 39.0, 50.0, np.nan, 44.99, 45.0]  # cold draws: steps 1 and 4
    trace.fallback[:] = [0.0, 1.0, 1.0, 0.0, np.nan, 1.0]          # step 4 not recorded
    summary = summarize(trace, meter_trace(trace, TariffParams(), 900.0), ComfortBand(), 900.0)
    assert summary["comfort_violations"] == 2
    assert summary["fallback_steps"] == 3
    assert summary["cold_tap_l"] == 10.0  # step 1 only: below the tap's 40 C
    assert "comfort violations 2 steps (10 L drawn below the tap's 40 C); fallback steps 3;" in format_summary(summary)


def test_a_cold_start_violates_comfort_once_and_readings_out_of_range_fall_back():
    """Closed loop: a tank started at 30 C makes the first draw (step 0) cold and is hot again by
    the second (step 15); a tank started at 90 C with readings plausible only up to 60 C is
    decided by the fallback exactly while a reading is above 60 C, with the element off."""
    draw = np.zeros(16)
    draw[[0, 15]] = 10.0
    result = run_in_process(Scenario(house=_house(draw), t_init_c=30.0))
    trace = result.trace
    assert trace.t_outlet_c[0] < 35.0 and trace.t_outlet_c[15] > 50.0  # the physics behind "once"
    assert summarize(trace, result.meter, ComfortBand(), 900.0)["comfort_violations"] == 1

    band = ComfortBand(plausible_max_c=60.0)
    result = run_in_process(Scenario(house=_house(np.full(96, 15.0)), t_init_c=90.0, band=band))
    trace = result.trace
    out_of_range = (trace.t_backup_c > 60.0) | (trace.t_mean_c > 60.0)
    assert 0 < out_of_range.sum() < 96
    np.testing.assert_array_equal(trace.fallback == 1, out_of_range)
    assert np.all(trace.u[out_of_range] == 0)
    summary = summarize(trace, result.meter, band, 900.0)
    assert summary["fallback_steps"] == out_of_range.sum()
    assert f"fallback steps {out_of_range.sum()};" in format_summary(summary)


def test_runs_are_deterministic():
    a = run_in_process(make_scenario(days=1, first_day=100)).trace
    b = run_in_process(make_scenario(days=1, first_day=100)).trace
    np.testing.assert_array_equal(a.t_top_c, b.t_top_c)


def test_launcher_refuses_bad_scenarios_before_starting_nodes(capsys):
    from ewh_control.launch.single import main
    assert main(["--days", "1", "--controller", "rbc", "--param", "t_rbc_h=30", "--no-record"]) == 2
    assert "t_rbc_h" in capsys.readouterr().err
    assert main(["--days", "1", "--house", "nowhere.csv", "--no-record"]) == 2
    assert "nowhere.csv" in capsys.readouterr().err


def test_launcher_types_controller_params_by_the_controller_fields(capsys):
    from ewh_control.launch.single import main, typed_controller_params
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
