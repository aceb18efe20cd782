"""The perfect-foresight optimum and the MPC controller (ewh_control.planning)."""


from datetime import datetime
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from ewh_control.agent.registry import make_controller
from ewh_control.control.decision import Observation
from ewh_control.control.rules import HysteresisController, RuleBasedController
from ewh_control.learning.env import EWHVecEnv, run_controllers
from ewh_control.planning import optimum
from ewh_control.planning.house_bound import proven_bound
from ewh_control.planning.model import TankModel
from ewh_control.planning.mpc import MPC_SOURCES, MPCController
from ewh_control.planning.optimum import realise, score, solve_house
from ewh_control.planning.problem import plan, run_window
from ewh_control.scoring.summary import summarize
from ewh_control.simulation.in_process import make_scenario, run_in_process
from ewh_sim.comfort import ComfortBand, backup_action
from ewh_sim.household import HouseholdData
from ewh_sim.importer import load_house
from ewh_sim.tank import TankParams, TwoLayerTank
from tariff_monitor.tariff import TariffParams

BAND, TANK, TARIFF = ComfortBand(), TankParams(), TariffParams()
_DECEMBER_6 = datetime(2021, 12, 6, tzinfo=ZoneInfo(TARIFF.timezone)).timestamp()   # a Monday, 00:00


@pytest.mark.parametrize("first_step", [36, 70])  # house1's day 0: morning PV, evening draws
def test_optimum_on_a_tiny_horizon_equals_brute_force_through_the_plant(brute_force, first_step):
    house = load_house("house1", days=1).window(first_step, 10)
    result = solve_house(house, margin_c=0.0, t_init_c=48.5)
    best_bill, _ = brute_force(house, 48.5)
    assert result.realised_eur == pytest.approx(best_bill, abs=1e-9)
    assert result.bound_eur <= best_bill + 1e-9


def test_bound_never_exceeds_a_realised_bill_on_the_first_days():
    """The proven bound (the larger of the LP and the Lagrangian day-MILP bound) under every
    baseline's realised bill, on each house's first two days; a week's optimum above it."""
    houses = [load_house(f"house{i}", days=2) for i in range(1, 6)]
    ctrls = [HysteresisController()] + [RuleBasedController(t_rbc_h=float(t)) for t in (10, 11, 12, 13)]
    env = EWHVecEnv([h for h in houses for _ in ctrls])
    out = run_controllers(env, ctrls * len(houses), env.n_steps)
    for i, house in enumerate(houses):
        bound, detail = proven_bound(house)
        assert detail["lagrangian_eur"] >= detail["lp_eur"] - 1e-9
        for j in range(len(ctrls)):
            row = {name: values[i * len(ctrls) + j] for name, values in out.items()}
            assert bound <= score(house, row, BAND, TARIFF, TANK)["bill_eur"]["total_eur"], (house.name, j)
    # house3's first week: relax-and-fix at the 0.2 K margin and at none; the cheaper with no
    # more cold draws is kept and scored, above the bound
    week = load_house("house3", days=7)
    first = solve_house(week)
    passes = first.passes
    tried = {k: v for k, v in passes.items() if k not in ("kept", "polish")}
    assert set(tried) == {"margin_0", "margin_0.2"}
    kept = passes[passes["kept"]]
    assert all(kept["bill_eur"] <= v["bill_eur"] or kept["comfort_violations"] < v["comfort_violations"]
               for v in tried.values())
    # then the polish, used only when it realises cheaper with no more cold draws
    polished = passes["polish"]
    assert polished["used"] == (polished["bill_eur"] < kept["bill_eur"]
                                and polished["comfort_violations"] <= kept["comfort_violations"])
    final = polished if polished["used"] else kept
    assert first.realised_eur == final["bill_eur"] == realise(week, first.u)[0]["bill_eur"]["total_eur"]
    assert first.bound_eur <= first.realised_eur
    assert first.realised["comfort_violations"] == 0
    # block_bound False (the grid's held-out houses): the same schedule, the year LP's bound alone
    lp_only = solve_house(week, block_bound=False)
    assert np.array_equal(lp_only.u, first.u) and lp_only.realised_eur == first.realised_eur
    assert lp_only.bound_eur == pytest.approx(first.bound_detail["lp_eur"], abs=1e-9)
    assert lp_only.bound_eur < first.bound_eur
    assert lp_only.bound_detail == {"lp_eur": lp_only.bound_eur, "min_peaks_kw": first.bound_detail["min_peaks_kw"]}


def test_mpc_with_perfect_forecasts_is_within_3_percent_of_the_optimum():
    days = 2
    house = load_house("house1", days=days)
    optimum = solve_house(house)
    scenario = make_scenario("house1", days=days, controller="mpc",
                             controller_params={"house": "house1", "pv_forecast": "perfect",
                                                "load_forecast": "perfect", "margin_c": 0.5})
    run = run_in_process(scenario)
    mpc_bill = summarize(run.trace, run.meter, BAND, house.step_s)["bill_eur"]["total_eur"]
    assert optimum.bound_eur <= mpc_bill <= 1.03 * optimum.realised_eur
    assert run.controller.failed_plans == 0


def test_bad_input_gives_clear_errors_or_the_documented_fallback():
    house = load_house("house1", days=1)
    with pytest.raises(ValueError, match="at least 4"):
        solve_house(house.window(0, 3))
    big = HouseholdData(name="bath", start_s=house.start_s, pv_w=house.pv_w[:8], load_w=house.load_w[:8],
                        draw_l=np.r_[0, 0, 2 * TANK.max_draw_l_per_step, np.zeros(5)])
    with pytest.raises(ValueError, match=r"draw_l\[2\].*comfort is infeasible"):
        solve_house(big)
    with pytest.raises(ValueError, match="time limits must be > 0"):
        solve_house(house.window(0, 8), time_limit_s=0)
    with pytest.raises(ValueError, match=r"integer_lookahead_steps within \[0, lookahead_steps\].*, 8, 9"):
        solve_house(house.window(0, 8), lookahead_steps=8, integer_lookahead_steps=9)
    # a time limit too short for any MILP: rounded LP schedules, still scored and bounded
    hurried = solve_house(house.window(0, 32), time_limit_s=1e-6)
    assert hurried.hit_time_limit and set(hurried.block_status) == {"rounded LP"}
    assert hurried.bound_eur <= hurried.realised_eur
    # the schedule is realised through the same plant as any controller
    again, _ = realise(house.window(0, 32), hurried.u)
    assert again["bill_eur"]["total_eur"] == hurried.realised_eur


def test_mpc_parameters_are_checked_and_it_runs_everywhere():
    assert isinstance(make_controller("mpc"), MPCController)
    for bad, match in (({"pv_forecast": "oracle"}, "pv_forecast"), ({"horizon_h": 0.5}, "horizon_h"),
                       ({"pv_forecast": "perfect"}, "house is needed"), ({"replan_steps": 0}, "replan_steps"),
                       ({"draw_lead_steps": 5}, "draw_lead_steps")):
        with pytest.raises(ValueError, match=match):
            MPCController(**bad)
    # the vectorised env (learned profiles, persistence PV) for a day; H has no reason to act
    house = load_house("house2", days=1)
    ctrl = MPCController()
    env = EWHVecEnv([house])
    trace = run_controllers(env, [ctrl], env.n_steps)
    assert ctrl.failed_plans == 0 and trace["u"].sum() > 0
    assert ctrl._state.draw.counts.sum() == env.n_steps - 1
    # the state the agent node saves restores into a fresh controller
    fresh = MPCController()
    fresh.load_state_arrays(ctrl.state_arrays())
    np.testing.assert_array_equal(fresh._state.draw.sums, ctrl._state.draw.sums)
    assert (fresh._state.month, fresh._state.peak_kw) == (ctrl._state.month, ctrl._state.peak_kw) != ("", 0.0)
    with pytest.raises(ValueError, match="lacks"):
        fresh.load_state_arrays({})


def test_mpc_plans_for_the_runs_band_and_tank_not_copies():
    band, tank = ComfortBand(t_min_c=50.0, t_max_c=60.0), TankParams(volume_l=150.0)
    ctrl = make_controller("mpc", band, tank)
    assert ctrl._band is band and ctrl._model.params is tank
    assert make_controller("rbc", band, tank).t_rbc_h == 11.0   # the others take neither
    with pytest.raises(ValueError, match="band: ComfortBand"):
        MPCController(band={"t_min_c": 50.0})


def test_warm_started_lp_gives_the_cold_lp_optimum_over_rolling_windows():
    """The MPC's HiGHS, warm from the previous window's shifted basis, and scipy's cold milp solve
    the same programmes to the same optimum (a day of rolling 24-h windows of house1); the MPC's
    HiGHS is the public highspy package, not scipy's private binding."""
    import highspy
    from scipy.optimize import Bounds, LinearConstraint, milp

    from ewh_control.planning.highs import WarmLP
    from ewh_control.planning.problem import programme

    house = load_house("house1", days=2)
    model = TankModel.from_params(TANK)
    stamps = house.start_s + house.step_s * np.arange(len(house))
    year = run_window(stamps, house.pv_w, house.load_w, model.draw_energy_j(house.draw_l), TARIFF, house.step_s)
    warm = WarmLP()
    assert isinstance(warm._h, highspy.Highs)
    t_c = 47.0
    for k in range(96):
        part = slice(k, k + 96)
        window = type(year)(pv_w=year.pv_w[part], load_w=year.load_w[part], e_draw_j=year.e_draw_j[part],
                            month=year.month[part], peak_weight_eur_per_kw=year.peak_weight_eur_per_kw,
                            peak_floor_kw=year.peak_floor_kw)
        hot = plan(model, window, t_c, 1.0, BAND, TARIFF, margin_c=1.0, integer=False, warm=warm)
        prog = programme(model, window, t_c, 1.0, BAND, TARIFF, margin_c=1.0)
        cold = milp(prog.cost, bounds=Bounds(prog.col_lo, prog.col_hi),
                    constraints=LinearConstraint(prog.a, prog.row_lo, prog.row_hi))
        assert hot.bound_eur == pytest.approx(cold.fun + prog.constant, rel=1e-7, abs=1e-9), k
        t_c = 46.0 + 8.0 * ((k * 7) % 10) / 10   # states the plant could be in
    assert warm.warm_starts >= 90


def test_mip_solves_keep_highs_c_prints_off_stdout_and_restore_it(capfd):
    """HiGHS's stray C-level line during MIP solves goes nowhere; stdout works again after."""
    import os

    from ewh_control.planning.highs import c_stdout_silenced

    with c_stdout_silenced():
        os.write(1, b"HighsMipSolverData::transformNewIntegerFeasibleSolution tmpSolver.run();\n")
    os.write(1, b"after\n")
    print("python print after")
    assert capfd.readouterr().out == "after\npython print after\n"


def test_the_optimum_is_cached_by_a_hash_of_its_inputs(tmp_path, monkeypatch):
    from ewh_control.planning import optimum

    house = load_house("house1", days=1).window(0, 24)
    first = optimum.solve_cached(house, tmp_path)
    monkeypatch.setattr(optimum, "solve_house", lambda *a, **k: pytest.fail("solved again"))
    again = optimum.solve_cached(house, tmp_path)
    assert (again.realised_eur, again.bound_eur) == (first.realised_eur, first.bound_eur)
    np.testing.assert_array_equal(again.u, first.u)
    np.testing.assert_array_equal(again.trace["p_ewh_w"], first.trace["p_ewh_w"])
    key = optimum.cache_key(house, TANK, BAND, TARIFF, optimum.SOLVER_DEFAULTS)
    changed = [optimum.cache_key(house, TankParams(volume_l=150.0), BAND, TARIFF, optimum.SOLVER_DEFAULTS),
               optimum.cache_key(house, TANK, BAND, TARIFF, {**optimum.SOLVER_DEFAULTS, "mip_rel_gap": 1e-2}),
               optimum.cache_key(house.window(0, 23), TANK, BAND, TARIFF, optimum.SOLVER_DEFAULTS)]
    assert key not in changed and len(set(changed)) == 3


def test_draw_heat_estimated_from_the_readings_matches_the_plant():
    """What the MPC learns draws from on any heater: the mean-temperature heat balance."""
    house = load_house("house1", days=2)
    model = TankModel.from_params(TANK)
    tank = TwoLayerTank(TANK, n=1, t_init_c=52.0)
    estimated = []
    for k in range(len(house)):
        t_prev = float(tank.t_mean_c[0])
        u = int(tank.t_backup_c[0] < 50.0)
        p = tank.step(u, house.draw_l[k]).p_el_w[0]
        estimated.append(model.estimate_draw_j(t_prev, float(tank.t_mean_c[0]), p))
    true = model.draw_energy_j(house.draw_l)
    assert sum(estimated) == pytest.approx(true.sum(), rel=0.02)
    drawn = true > 0
    assert np.corrcoef(np.array(estimated)[drawn], true[drawn])[0, 1] > 0.99


def test_model_tracks_the_two_layer_plant():
    house = load_house("house3", days=2)
    result = solve_house(house)
    cal = result.calibration
    assert cal["one_step_t_mean_rms_k"] < 0.01 and cal["day_ahead_t_backup_rms_k"] < 1.0
    obs = Observation(stamp_s=house.start_s, t_backup_c=48.0, t_mean_c=50.0, pv_w=0.0, load_w=300.0, u_prev=0)
    assert TankModel.from_params(TANK).state_from_readings(obs.t_backup_c, obs.t_mean_c) == (50.0, 6.0)


def test_mpc_in_the_ros_loop_equals_the_in_process_run(ros_domain, ros_run, run_node):
    """The agent node runs `controller:=mpc` step for step as the in-process loop (half a day)."""

    from ewh_control.scoring.summary import Trace

    scenario = make_scenario(days=0.5, controller="mpc")
    trace, tariff_last, _ = ros_run(scenario, True, days=0.5)
    expected = run_in_process(scenario)
    for name in Trace.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(trace, name), getattr(expected.trace, name), err_msg=name)
    assert tariff_last["bill_eur"] == expected.meter.bill().total_eur
    out = run_node("ewh_control.agent.node", "controller:=mpc", "pv_forecast:=oracle")
    assert out.returncode == 2 and "pv_forecast" in out.stderr and "Traceback" not in out.stderr


def test_the_commands_write_their_outputs(tmp_path):
    import json

    from ewh_control.planning import compare, optimum

    assert optimum.main(["--house", "house1", "--days", "1", "--out", str(tmp_path / "opt")]) == 0
    summary = json.loads((tmp_path / "opt" / "summary.json").read_text())["houses"][0]
    assert summary["bound_eur"] <= summary["realised_bill_eur"]
    schedule = (tmp_path / "opt" / "house1" / "schedule.csv").read_text().splitlines()
    assert schedule[0] == "stamp_s,u" and len(schedule) == 97
    assert set(summary["passes"]) == {"margin_0.2", "margin_0", "kept", "polish"}
    assert optimum.main(["--house", "house1", "--days", "1", "--second-margin", "none",
                         "--polish-time-limit", "none", "--out", str(tmp_path / "one")]) == 0
    one = json.loads((tmp_path / "one" / "summary.json").read_text())["houses"][0]
    assert one["passes"] == {"margin_0.2": summary["passes"]["margin_0.2"], "kept": "margin_0.2"}
    assert optimum.main(["--house", "house1", "--days", "1", "--time-limit", "0", "--out", str(tmp_path)]) == 2
    assert optimum.main(["--house", "house1", "--days", "1", "--bound-refine-blocks", "-1",
                         "--out", str(tmp_path)]) == 2
    assert compare.main(["--house", "house1", "--days", "1", "--forecast", "persistence", "--skip-baselines",
                         "--out", str(tmp_path / "cmp")]) == 0
    lines = (tmp_path / "cmp" / "compare.csv").read_text().splitlines()
    assert lines[1].startswith("house1,mpc_persistence,")



def _lp_or_inf(model, window, t, s, band, **kwargs) -> float:
    """The window LP's optimum, inf where it is infeasible (that command cannot keep comfort)."""
    try:
        return plan(model, window, t, s, band, TARIFF, **kwargs).bound_eur
    except ValueError:
        return np.inf


def test_mpc_takes_the_cheaper_binary_first_command_where_its_lp_is_fractional():
    """December evenings of house2, MPC learning from scratch: where the LP's u_0 is fractional
    (heating a fraction that fills the month's peak so far, or just the heat a forecast draw
    needs), rounding at 0.5 is not the cheaper command. MPC's command must be the cheaper of
    u_0 = 0 and u_0 = 1 in its own programme (the rest relaxed, the same comfort floors), and
    heat where not heating cannot keep them, but where heating now would set a new month peak
    and waiting is cheaper (the peak guard, see the appliance test below)."""
    house = load_house("house2", days=64).window(61 * 96, 280)
    ctrl = MPCController()
    band, tank = ComfortBand(), TwoLayerTank(TANK)
    model = TankModel.from_params(TANK)
    u_prev, fractional, rounding_differs, waited = 0, 0, 0, 0
    for k in range(len(house)):
        obs = Observation(house.stamp_s(k), float(tank.t_backup_c[0]), float(tank.t_mean_c[0]),
                          float(house.pv_w[k]), float(house.load_w[k]), u_prev)
        u = ctrl.act(obs)
        window = ctrl.window(obs)
        t, s = model.state_from_readings(obs.t_backup_c, obs.t_mean_c)
        kwargs = dict(margin_c=ctrl.margin_c, integer=False)
        relaxed = plan(model, window, t, s, band, TARIFF, **kwargs)
        if 1e-6 < relaxed.u[0] < 1 - 1e-6:
            fractional += 1
            off, on = (_lp_or_inf(model, window, t, s, band, fix_first=u0, **kwargs) for u0 in (0, 1))
            cheaper = int(on < off - 1e-7)
            if u != cheaper and cheaper == 1:   # the peak guard may wait (see the appliance test)
                new_peak = (window.load_w[0] - window.pv_w[0] + model.p_w) / 1000 > window.peak_floor_kw[0]
                wait = _lp_or_inf(model, window, t, s, band, u_first=0, **kwargs)
                assert new_peak and wait < on, (k, relaxed.u[0], on, wait, u)
                waited += 1
            else:
                assert u == cheaper or abs(on - off) <= 1e-7, (k, relaxed.u[0], on, off, u)
            rounding_differs += int(relaxed.u[0] >= 0.5) != cheaper
        u_prev = int(backup_action(tank.t_backup_c, u, band)[0])
        tank.step(u_prev, min(house.draw_l[k], TANK.max_draw_l_per_step))
    assert fractional >= 10 and rounding_differs >= 1 and waited <= 2


def test_mpc_does_not_heat_on_top_of_an_unforeseen_appliance_load_when_the_tank_can_wait():
    """Three December days: a 30 L draw every evening at 21:00 (learned, so planned at its bin's
    mean + 1 sigma), and on the last day unforeseen 10 L draws at 19:00-19:30 and a 4.8 kW
    appliance at 21:00. The draw is too big for the 2 K margin, so the comfort floor after it is
    what full heating from now reaches: before the fix that forced the element on in the very
    quarter the appliance ran (month peak 7.2 kW against HC's 4.8). T_b at 21:15 stays above T_min
    without heating at 21:00, so MPC must wait: its month peak and cold draws no worse than HC's."""
    load, draw = np.full(3 * 96, 300.0), np.zeros(3 * 96)
    draw[[7 * 4, 96 + 7 * 4, 192 + 7 * 4]] = 20.0            # 07:00
    draw[[21 * 4, 96 + 21 * 4, 192 + 21 * 4]] = 30.0         # 21:00
    draw[192 + 19 * 4:192 + 19 * 4 + 3] = 10.0                # last day 19:00-19:30, not foreseen
    load[192 + 21 * 4] = 4800.0                               # last day 21:00, not foreseen
    house = HouseholdData(name="appliance", start_s=_DECEMBER_6, pv_w=np.zeros(3 * 96), load_w=load, draw_l=draw)
    env = EWHVecEnv([house] * 2, tank=TANK, band=BAND)
    trace = run_controllers(env, [HysteresisController(), MPCController()], env.n_steps)
    hc, mpc = (score(house, {k: v[i] for k, v in trace.items()}, BAND, TARIFF, TANK) for i in (0, 1))
    assert trace["u"][1][192 + 21 * 4] == 0
    assert mpc["mmp_kw"] <= hc["mmp_kw"] + 1e-9 and hc["mmp_kw"] < 5.0
    assert mpc["comfort_violations"] <= hc["comfort_violations"]


def test_mpc_is_ready_for_a_draw_that_comes_early_before_an_appliance_runs():
    """Three December days with a 30 L draw at 21:00; on the last it comes at 20:30, and a 4.8 kW
    appliance runs 20:45-21:15. Planned in its own quarter, the draw found the tank at its floor
    and the backup H heated on top of the appliance (7.2 kW); planned a quarter early
    (draw_lead_steps 1) the tank is ready and the month peak is the appliance's."""
    load, draw = np.full(3 * 96, 300.0), np.zeros(3 * 96)
    draw[[7 * 4, 96 + 7 * 4]] = 20.0
    draw[[7 * 4 + 192, 21 * 4, 96 + 21 * 4, 192 + 21 * 4 - 2]] = (20.0, 30.0, 30.0, 30.0)
    load[192 + 21 * 4 - 1:192 + 21 * 4 + 2] = 4800.0
    house = HouseholdData(name="early", start_s=_DECEMBER_6, pv_w=np.zeros(3 * 96), load_w=load, draw_l=draw)
    env = EWHVecEnv([house] * 2, tank=TANK, band=BAND)
    trace = run_controllers(env, [HysteresisController(), MPCController()], env.n_steps)
    hc, mpc = (score(house, {k: v[i] for k, v in trace.items()}, BAND, TARIFF, TANK) for i in (0, 1))
    assert mpc["mmp_kw"] <= 4.8 + 1e-9 < hc["mmp_kw"]
    assert mpc["comfort_violations"] <= hc["comfort_violations"]


@pytest.mark.parametrize("module, sources", [("optimum.py", optimum.OPTIMUM_SOURCES),
                                             ("mpc.py", MPC_SOURCES)])
def test_the_cache_keys_hash_every_planning_module_they_run(module, sources):
    """OPTIMUM_SOURCES (MPC_SOURCES) is optimum.py (mpc.py) and the planning modules it imports,
    transitively (so an MPC change keeps the optimum's cache and the other way round, a change to
    what either runs solves it again)."""
    import ast

    here = Path(optimum.__file__).parent
    seen, todo = set(), [module]
    while todo:
        name = todo.pop()
        seen.add(name)
        for node in ast.walk(ast.parse((here / name).read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("ewh_control.planning."):
                found = node.module.rsplit(".", 1)[1] + ".py"
                if found not in seen:
                    todo.append(found)
    assert seen == set(sources)
