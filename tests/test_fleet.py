"""The fleet study (issue #25 part 2): its batched year against the scalar controllers and the
project's own meter, the same numbers on both executors and any chunk size, its bad input."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from ewh_control.control.rules import HysteresisController, RuleBasedController
from ewh_control.experiment import fleet, fleet_sim
from ewh_control.experiment import fleet_houses as fh
from ewh_control.learning.checkpoint import with_config
from ewh_control.learning.env import EWHVecEnv, run_controllers
from ewh_control.learning.policy import PPOController
from ewh_control.scoring.summary import summarize_arrays
from ewh_sim.comfort import ComfortBand
from tariff_monitor.tariff import TariffParams

SCALAR = {"hc": lambda tank: HysteresisController(),
          "rbc13": lambda tank: RuleBasedController(t_rbc_h=fleet_sim.BEST_T_RBC_H),
          # the agent configured with its tank, for the comfort floor's draw estimate
          "shipped": lambda tank: PPOController(volume_l=tank.volume_l, rated_power_w=tank.rated_power_w)}


def _mixed_specs(seed: int, per_tank: int = 3) -> list[fh.HouseSpec]:
    """The first houses of a fleet with each tank size `per_tank` times (PV and none among them)."""
    specs, count = [], {}
    for i in range(200):
        s = fh.sample_house(seed, i)
        if count.get(s.tank, 0) < per_tank:
            specs.append(s)
            count[s.tank] = count.get(s.tank, 0) + 1
    assert sorted(count.values()) == [per_tank] * len(fh.TANK_SIZES)
    assert any(s.kwp > 0 for s in specs) and any(s.kwp == 0 for s in specs)
    return specs


@pytest.mark.parametrize("controller", fleet_sim.CONTROLLERS)
def test_batched_year_equals_the_scalar_controllers_and_the_meter(controller):
    """Every house's bill, MMP, cold draws, offtake and peak, and the feeder, exactly as
    run_controllers with the scalar controller's act() and summarize_arrays (TariffMeter) give."""
    days = 8
    specs = _mixed_specs(3)
    houses = [fh.build_house(3, s, days) for s in specs]
    metrics, feeder = fleet_sim.simulate(fleet_sim.prepare(houses, specs, days), controller)
    catalogue = fh.tank_catalogue()
    expected_feeder = np.zeros(days * 96, np.int64)
    for i, (house, spec) in enumerate(zip(houses, specs)):
        tank = catalogue[spec.tank]
        env = EWHVecEnv([house], tank=tank, t_init_c=spec.t_init_c)
        trace = run_controllers(env, [SCALAR[controller](tank)], days * 96)
        row = {k: v[0] for k, v in trace.items()}
        s = summarize_arrays(house, row, ComfortBand(), TariffParams(), tank)
        net_w = row["p_ewh_w"] + house.load_w - house.pv_w
        expected_feeder += np.floor(net_w * 1000.0 + 0.5).astype(np.int64)
        got = {k: metrics[k][i] for k in ("bill_eur", "mmp_kw", "cold_draws", "offtake_kwh", "peak_kw")}
        assert got == {"bill_eur": s["bill_eur"]["total_eur"], "mmp_kw": s["mmp_kw"],
                       "cold_draws": s["comfort_violations"], "offtake_kwh": s["offtake_kwh"],
                       "peak_kw": net_w.max() / 1000.0}, (controller, i)
    np.testing.assert_array_equal(feeder, expected_feeder)


def test_a_house_does_not_depend_on_its_chunk():
    """House i is drawn from (seed, i) alone: the same series whichever chunk builds it."""
    a = fh.build_house(7, fh.sample_house(7, 5), 2)
    b = fh.build_house(7, fh.sample_house(7, 5), 2)
    c = fh.build_house(8, fh.sample_house(8, 5), 2)
    assert np.array_equal(a.load_w, b.load_w) and np.array_equal(a.draw_l, b.draw_l)
    assert not np.array_equal(a.load_w, c.load_w)


def test_fleet_houses_have_their_sampled_yearly_load():
    """A year of a house (without PV: no PV library needed) has on average the yearly kWh sampled
    for it (size_for_kwh on the year, load drawn per event), within sampling error."""
    specs = [s for s in (fh.sample_house(5, i) for i in range(120)) if s.kwp == 0][:40]
    ratio = np.array([fh.build_house(5, s, 365).load_w.sum() * 900.0 / 3.6e6 / s.load_kwh for s in specs])
    assert len(specs) == 40 and 0.0 < ratio.std() < 0.1
    assert abs(ratio.mean() - 1.0) < 4 * ratio.std(ddof=1) / np.sqrt(ratio.size), ratio.mean()


def test_chunk_size_does_not_change_the_numbers():
    one = fleet.run_fleet(1, 30, 3, 30, "local", progress=False, workers=1)
    many = fleet.run_fleet(1, 30, 3, 7, "local", progress=False, workers=1)
    assert one["chunks"] == 1 and many["chunks"] == 5
    for c in fleet_sim.CONTROLLERS:
        np.testing.assert_array_equal(one["feeder_mw"][c], many["feeder_mw"][c])
        for m in fleet_sim.METRICS:
            np.testing.assert_array_equal(one["metrics"][c][m], many["metrics"][c][m])


def _cli(*args, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ewh_control.experiment.fleet", *args],
                          capture_output=True, text=True, timeout=600, cwd=cwd)


@pytest.mark.slow
def test_a_thousand_houses_give_the_same_fleet_json_on_both_executors(tmp_path):
    """1,000 houses x 7 days on local worker processes and on a local Ray instance (other chunk
    sizes): the same fleet.json numbers, its schema, the figures; no Ray process left."""
    local, ray = tmp_path / "local", tmp_path / "ray"
    a = _cli("--houses", "1000", "--days", "7", "--executor", "local", "--chunk", "300", "--out", str(local))
    assert a.returncode == 0, a.stderr
    b = _cli("--houses", "1000", "--days", "7", "--executor", "ray", "--chunk", "125", "--out", str(ray),
             "--no-figures")
    assert b.returncode == 0, b.stderr
    x, y = (json.loads((d / "fleet.json").read_text()) for d in (local, ray))
    assert x["houses"] == y["houses"] == 1000 and x["house_years_per_s"] > 0
    assert x["controllers"] == y["controllers"] and x["sampled"] == y["sampled"]
    for name in ("shipped", "hc", "rbc13"):
        r = x["controllers"][name]
        for key in ("feeder_peak_kw", "mean_bill_eur", "mean_mmp_kw", "mean_cold_draws"):
            assert isinstance(r[key], float) and np.isfinite(r[key])
        assert r["diversity_factor"] > 1.0 and r["mean_mmp_kw"] >= 2.5
    for png in ("fleet_load_duration.png", "fleet_days.png", "fleet_distributions.png"):
        assert (local / png).stat().st_size > 10_000
    feeders = [np.load(d / "feeder.npz") for d in (local, ray)]
    for c in fleet_sim.CONTROLLERS:
        np.testing.assert_array_equal(feeders[0][c], feeders[1][c])
    assert x["controllers"]["hc"]["feeder_peak_kw"] == pytest.approx(feeders[0]["hc"].max())


@pytest.mark.parametrize("args, says", [
    (["--houses", "0"], "--houses must be a whole number >= 1, got '0'"),
    (["--houses", "10", "--chunk", "ten"], "--chunk must be a whole number >= 1, got 'ten'"),
    (["--houses", "10", "--days", "366"], "--days must be within 1..365, got 366"),
    (["--houses", "10", "--executor", "dask"], "--executor must be one of local, ray, got 'dask'"),
    (["--houses", "10", "--address", "127.0.0.1:6379"], "--address needs --executor ray"),
    (["--houses", "10", "--checkpoint", "/nonexistent/actor.safetensors"], "/nonexistent/actor.safetensors"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, says):
    out = tmp_path / "out"
    assert fleet.main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and says in err, err
    assert not out.exists()


@pytest.mark.parametrize("kind, net_load", [("expert", False), ("expert", True), ("fc", False), ("fc", True)])
def test_kernel_actor_decides_as_the_numpy_policy(kind, net_load):
    """The compiled forward pass of any actor the loader gives (expert or fully connected, with
    or without the net-load input) against NumpyPolicy.p_on >= 0.5, the agent node's decision,
    on random weights that make every input and every hour matter. Only a P(u=1) within 1e-5 of
    0.5 may round the other way (BLAS sums in another order)."""
    from ewh_control.experiment.fleet_kernel import _actor_u
    from ewh_control.learning.config import N_HOURS, PPOConfig
    from ewh_control.learning.numpy_policy import NumpyPolicy

    rng = np.random.default_rng(4)
    n_in, width = 5 + net_load, 8
    shapes = ([(n_in, width), (width, width), (N_HOURS, width, 1)] if kind == "expert"
              else [(n_in, width), (width, width), (width, 1)])
    layers = [(rng.normal(0, 1.5, s).astype(np.float32), rng.normal(0, 0.5, s[:-2] + s[-1:]).astype(np.float32))
              for s in shapes]
    band = ComfortBand()
    cfg = PPOConfig(actor=kind, actor_net_load=net_load, fc_actor_hidden=width)
    n = 4000
    t_b, t_mean = rng.uniform(43, 57, n), rng.uniform(40, 60, n)
    f_e, share, q, net = rng.uniform(0, 1, n), rng.uniform(0, 1, n), rng.integers(0, 96, n), rng.normal(0, 0.5, n)
    inputs = np.stack([t_b, t_mean, f_e, share, q] + ([net] if net_load else []), axis=1).astype(np.float32)
    p = NumpyPolicy(cfg, band, layers).probabilities(inputs)
    free = (p > 0) & (p < 1)
    w, bias = layers[2]  # centre the output bias on the median logit: both decisions common
    layers[2] = (w, (bias - np.median(np.log(p[free]) - np.log1p(-p[free]))).astype(np.float32))
    policy = NumpyPolicy(cfg, band, layers)
    arrays = fleet_sim.kernel_actor(policy)
    want, close = [], []
    for i in range(n):
        x = np.array([t_b[i], t_mean[i], f_e[i], share[i], q[i]] + ([net[i]] if net_load else []), np.float32)
        p = policy.p_on(x)
        want.append(p >= 0.5)
        close.append(abs(p - 0.5) < 1e-5)
    got = np.zeros(n, bool)
    for quarter in range(96):  # the kernel's pass: the inputs of one quarter at once
        at = np.flatnonzero(q == quarter)
        buffers = [np.empty(shape, np.float32) for shape in ((n_in, at.size), (width, at.size), (width, at.size),
                                                            at.size, at.size)]
        u = np.full(at.size, -1.0)
        _actor_u(t_b[at], t_mean[at], f_e[at], share[at], quarter, net[at], np.float32(45.0), np.float32(10.0),
                 np.float32(55.0), *arrays[:7], arrays[7], arrays[8], *buffers, u)
        assert set(u.tolist()) <= {0.0, 1.0}
        got[at] = u == 1.0
    want, close = np.array(want), np.array(close)
    assert 0.1 < want.mean() < 0.9  # both decisions common: the test can tell a wrong pass
    assert np.all((got == want) | close), np.flatnonzero(got != want)


@pytest.mark.slow
def test_a_simulated_two_node_ray_cluster_gives_the_same_numbers(tmp_path):
    """Ray's own test cluster (two nodes of one CPU on this machine) joined with --address: the
    same fleet.json numbers as the in-process run."""
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False,
                                                            "node_ip_address": "127.0.0.1"})
    try:
        cluster.add_node(num_cpus=1, node_ip_address="127.0.0.1")
        r = _cli("--houses", "40", "--days", "3", "--executor", "ray", "--address", cluster.address,
                 "--chunk", "6", "--out", str(tmp_path), "--no-figures")
    finally:
        cluster.shutdown()
    assert r.returncode == 0, r.stderr
    got = json.loads((tmp_path / "fleet.json").read_text())
    run = fleet.run_fleet(0, 40, 3, 40, "local", progress=False, workers=1)
    want = fleet.summary(run, 0, 3, 40, "local")
    assert got["controllers"] == json.loads(json.dumps(want["controllers"]))


def _session(sid: int) -> list[int]:
    """Live processes of session `sid` (what a terminal's Ctrl-C reaches)."""
    found = []
    for entry in os.listdir("/proc"):
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[3]) == sid and fields[0] not in "ZX":
            found.append(int(entry))
    return found


@pytest.mark.slow
@pytest.mark.parametrize("executor", ["local", "ray"])
def test_ctrl_c_stops_the_fleet_cleanly(tmp_path, executor):
    """Ctrl-C (SIGINT to the foreground group) once chunks are done: exit 130 with one line,
    nothing written, no process of the run left."""
    err = tmp_path / "stderr"
    with open(err, "w") as f:
        # 5,000 chunks: far more than a loaded machine runs between the first and the signal
        proc = subprocess.Popen([sys.executable, "-m", "ewh_control.experiment.fleet", "--houses", "20000",
                                 "--days", "20", "--chunk", "4", "--executor", executor,
                                 "--out", str(tmp_path / "out")], stderr=f, stdout=subprocess.DEVNULL,
                                start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while " 1/5000 " not in err.read_text() and " 2/5000 " not in err.read_text():
            assert proc.poll() is None and time.monotonic() < deadline, err.read_text()
            time.sleep(0.2)
        if executor == "ray":  # a local Ray instance listens on the loopback only
            pids = set(_session(proc.pid))
            ss = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True).stdout.splitlines()
            bound = [line.split()[3] for line in ss if any(f"pid={p}," in line for p in pids)]
            assert bound and all(a.startswith(("127.0.0.1:", "[::ffff:127.0.0.1]:")) for a in bound), bound
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=120) == 130
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    lines = [line for line in err.read_text().replace("\r", "\n").splitlines() if line.strip()]
    assert lines[-1] == "fleet: interrupted; workers stopped, nothing written", lines[-5:]
    assert not any("Traceback" in line for line in lines), lines
    assert not (tmp_path / "out").exists()
    deadline = time.monotonic() + 60
    while _session(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _session(proc.pid) == []


@pytest.mark.parametrize("floor", [{"comfort_floor_peak_hours": 3},
                                   {"comfort_floor_draw_days": 7, "comfort_floor_draw_l": 5.0},
                                   {"comfort_floor_draw_days": 7, "comfort_floor_day_ago": True},
                                   {"comfort_floor_draw_days": 7, "comfort_floor_draw_hours": 3},
                                   {"comfort_floor_draw_days": 7, "comfort_floor_preempt_c": 2.0}])
def test_the_comfort_floors_variants_run_alike_in_the_fleet(tmp_path, floor):
    """The shipped actor behind a floor with the peak trigger (comfort_floor_peak_hours), or with
    a week's mean draw as forecast (comfort_floor_draw_days), a day ago's beside it
    (comfort_floor_day_ago), the coming 3 hours' (comfort_floor_draw_hours), or heating ahead of
    the backup (comfort_floor_preempt_c): the batched year decides as the agent node's controller,
    house for house, and the variant heats otherwise than the shipped."""
    days = 8
    specs = _mixed_specs(3)
    houses = [fh.build_house(3, s, days) for s in specs]
    inputs = fleet_sim.prepare(houses, specs, days)
    variant = tmp_path / "variant.safetensors"
    with_config(fleet_sim.SHIPPED_POLICY, variant, **floor)
    metrics, _ = fleet_sim.simulate(inputs, "shipped", str(variant))
    shipped, _ = fleet_sim.simulate(inputs, "shipped")
    catalogue = fh.tank_catalogue()
    for i, (house, spec) in enumerate(zip(houses, specs)):
        tank = catalogue[spec.tank]
        env = EWHVecEnv([house], tank=tank, t_init_c=spec.t_init_c)
        agent = PPOController(checkpoint=str(variant), volume_l=tank.volume_l, rated_power_w=tank.rated_power_w)
        trace = run_controllers(env, [agent], days * 96)
        s = summarize_arrays(house, {k: v[0] for k, v in trace.items()}, ComfortBand(), TariffParams(), tank)
        assert (metrics["bill_eur"][i], metrics["cold_draws"][i]) == (s["bill_eur"]["total_eur"],
                                                                        s["comfort_violations"]), i
    assert metrics["ewh_kwh"].sum() != shipped["ewh_kwh"].sum()


@pytest.mark.parametrize("lever", [{"comfort_floor_adapt_step_c": 0.5}, {"comfort_floor_volume_margin_c": 0.0},
                                   {"comfort_floor_peak_volume_margin_c": 1.0}])
def test_the_fleet_refuses_a_floor_that_runs_model_tanks(tmp_path, lever):
    """The compiled year has no model tanks for the adaptive raise or the draw volumes' trigger:
    refused, not run as a fixed raise."""
    variant = tmp_path / "variant.safetensors"
    with_config(fleet_sim.SHIPPED_POLICY, variant, **lever)
    with pytest.raises(ValueError, match="adaptive raise or its draw volumes"):
        fleet_sim.actor_arrays(str(variant))


def test_the_shipped_learners_comfort_floor_acts_in_the_fleet(monkeypatch):
    """The batched year runs the shipped actor's comfort floor (the scalar equality above holds
    with it): switched off, the same houses heat less and draw colder."""
    days = 8
    specs = _mixed_specs(3)
    inputs = fleet_sim.prepare([fh.build_house(3, s, days) for s in specs], specs, days)
    with_floor, _ = fleet_sim.simulate(inputs, "shipped")
    arrays = fleet_sim.actor_arrays(fleet_sim.SHIPPED_POLICY)
    assert arrays[-1][0] > 0  # the shipped checkpoint has a floor
    monkeypatch.setattr(fleet_sim, "actor_arrays", lambda _: (*arrays[:-1], np.r_[np.zeros(5), 1.0, 0.0, 1.0, 0.0]))
    without, _ = fleet_sim.simulate(inputs, "shipped")
    assert with_floor["ewh_kwh"].sum() > without["ewh_kwh"].sum()
    assert with_floor["cold_draws"].sum() <= without["cold_draws"].sum()
