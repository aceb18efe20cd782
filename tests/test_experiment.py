"""The experiment grid end to end (quick preset, run once): report files, numbers consistent
with the tariff, resume without retraining, and a work dir of another configuration refused;
then the same grid on Ray (issue #25), started on a local Ray instance and stopped by Ctrl-C,
resumed on a simulated 2-node cluster (`--address`) with a worker killed mid-training, gives the
local executor's runs.csv row for row (timing columns aside). One file: both take the session's
quick grid, and the suite's workers (pytest-xdist) share out whole files.

The optimum and its bound are solved under wall-clock time limits (HiGHS), so a re-solve on a
loaded machine may end at another bound; the Ray grid starts from the local grid's optimum cache
(input-hashed, as a rerun would), and every other job is recomputed on Ray.
"""

import csv
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ewh_control.experiment import grid as experiment
from ewh_control.learning.checkpoint import CheckpointError
from ewh_sim.datasets import builtin_house
from tariff_monitor.tariff import TariffParams

pytestmark = pytest.mark.slow

PRESET = experiment.PRESETS["quick"]
FIGURES = ("days.png", "year.png", "houses.png", "scatter.png", "learning.png", "share.png")
YARDSTICKS = ["optimum"] + [f"mpc_{f}" for f in PRESET.mpc_forecasts]  # rows with a trace


@pytest.fixture(scope="module")
def grid(quick_grid):
    """The quick grid, run once (conftest): (report folder, work folder, runs.csv as dicts)."""
    return quick_grid


def covered_year_fraction(house) -> float:
    """Metered share of each local calendar month's real length (DST included), summed, / 12."""
    tz = TariffParams().timezone
    stamps = pd.to_datetime(house.start_s + house.step_s * np.arange(len(house)), unit="s", utc=True)
    fraction = 0.0
    for month, steps in Counter(stamps.tz_convert(tz).strftime("%Y-%m")).items():
        start = pd.Timestamp(f"{month}-01", tz=tz)
        length_s = (start + pd.offsets.MonthBegin(1) - start).total_seconds()
        fraction += steps * house.step_s / length_s
    return fraction / 12


def test_report_files_exist_and_are_linked(grid):
    out, _, _ = grid
    for name in ("runs.csv", "config.json", "versions.json", "report.md") + FIGURES:
        assert (out / name).stat().st_size > 0, name
    report = (out / "report.md").read_text()
    for name in FIGURES:
        assert f"]({name})" in report, name
        png = (out / name).read_bytes()
        assert png.startswith(b"\x89PNG") and len(png) < 150_000, name
    assert "preset `quick`" in report and "wall time" in report
    goals = report.split("## Issue #24 goals")[1]   # the shipped learner's, online and greedy
    assert "shipped, online" in goals and "shipped, greedy" in goals
    assert all(f"- L{i} " in goals for i in range(1, 5))
    config = json.loads((out / "config.json").read_text())
    assert config["preset"] == "quick" and config["optimum"]["bound_refine_blocks"] == 0
    assert "optimum_settings" not in config["grid"]   # in "optimum": a work dir of before still matches
    versions = json.loads((out / "versions.json").read_text())   # what a re-run is compared on
    assert {"cpu", "cpu_simd", "numpy", "torch", "git_commit"} <= versions.keys()
    # L5: every job's CPU, measured by the run that computed it; quick has no held-out houses
    jobs = {(j["job"], j.get("house")): j for j in versions["job_cpu_s"]}
    assert sorted(jobs) == sorted([("baselines (HC, RBC; every house)", None), ("training ppo", None),
                                   ("training expert_ppo", None), ("training shipped", None),
                                   *[(k, h) for k in ("optimum", "mpc_persistence") for h in ("house1", "house2")]])
    assert all(j["cpu_s"] > 0 for j in jobs.values())
    assert [k for k, j in jobs.items() if j["part"] == "issue24"] == [("training shipped", None)]
    paper = sum(j["cpu_s"] for j in jobs.values() if j["part"] == "paper")
    ratio = (paper + jobs["training shipped", None]["cpu_s"]) / paper
    assert "- L5 the grid's CPU time with issue #24's additions at most 1.5x without them: " in goals
    assert f"({ratio:.2f}x: " in goals


def test_controllers_and_runs_as_the_preset_says(grid):
    _, _, rows = grid
    runs = Counter((r["house"], r["controller"], r["run"], r["seed"]) for r in rows)
    expected = Counter()
    for house in PRESET.houses:
        for c in ["hc"] + [f"rbc{t:g}" for t in PRESET.t_rbc_h] + YARDSTICKS + ["optimum_bound"]:
            expected[(house, c, "0", "")] += 1
        for c in [a + mode for a in experiment.ACTORS for mode in ("", "_greedy")]:
            for run, seed in enumerate(PRESET.seeds):
                expected[(house, c, str(run), str(seed))] += 1
    assert runs == expected


def test_bill_and_mmp_follow_from_the_csv_columns(grid):
    _, _, rows = grid
    p = TariffParams()
    fraction = {h: covered_year_fraction(builtin_house(h, days=PRESET.days)) for h in PRESET.houses}
    for r in rows:
        if r["controller"] == "optimum_bound":  # a bill without a run: below every run's
            assert all(float(r["bill_eur"]) <= float(o["bill_eur"]) for o in rows if o["house"] == r["house"]
                       and o is not r)
            continue
        peaks = [float(v) for k, v in r.items() if k.startswith("peak_kw_")]
        assert len(peaks) == 1 and min(peaks) >= p.peak_floor_kw  # 28 days of October
        mmp = float(r["mmp_kw"])
        assert mmp == pytest.approx(np.mean(peaks), rel=1e-12)
        offtake = float(r["offtake_kwh"])
        parts = {"energy_eur": p.energy_price_eur_per_kwh * offtake,
                 "capacity_eur": p.capacity_price_eur_per_kw_year * mmp * fraction[r["house"]],
                 "energy_tax_eur": p.energy_tax_eur_per_kwh * offtake,
                 "fixed_tax_eur": p.fixed_tax_eur_per_year * fraction[r["house"]]}
        for name, value in parts.items():
            assert float(r[name]) == pytest.approx(value, rel=1e-9), (r["house"], r["controller"], name)
        assert float(r["bill_eur"]) == pytest.approx(sum(parts.values()), rel=1e-9)


def test_comfort_violations_in_runs_csv_are_each_traces_cold_draws(grid):
    """Recounted from the work folder's raw per-step outlet temperatures and the houses' draws."""
    from ewh_control.learning.checkpoint import load_checkpoint
    from ewh_sim.comfort import ComfortBand

    _, work, rows = grid
    t_min = ComfortBand().t_min_c
    draws = {h: builtin_house(h, days=PRESET.days).draw_l for h in PRESET.houses}
    expected = {}
    with np.load(experiment._baseline_path(PRESET, work)) as z:
        for h in PRESET.houses:
            for c in ["hc"] + [f"rbc{t:g}" for t in PRESET.t_rbc_h]:
                expected[(h, c, "0")] = int(np.sum((draws[h] > 0) & (z[f"{h}.{c}.t_outlet_c"] < t_min)))
    for controller, run_dir in experiment.RUN_DIRS.items():
        tensors, meta = load_checkpoint(work / "train" / run_dir / "final.safetensors")
        outlet = tensors["trace.t_outlet_c"].numpy()
        per_agent = len(outlet) // len(meta["agents"])
        for j, agent in enumerate(meta["agents"]):
            run = PRESET.seeds.index(agent["seed"])
            cold = (draws[agent["house"]] > 0) & (outlet[j * per_agent] < t_min)
            expected[(agent["house"], controller, str(run))] = int(cold.sum())
            greedy = tensors["greedy.t_outlet_c"].numpy()[j * per_agent]   # the *_greedy rows
            cold = (draws[agent["house"]] > 0) & (greedy < t_min)
            expected[(agent["house"], f"{controller}_greedy", str(run))] = int(cold.sum())
    cached = sorted((work / experiment.OPTIMUM_DIR).iterdir())
    for h in PRESET.houses:   # the grid's own optimum, read back from its cache (nothing solved)
        traces = {"optimum": experiment._house_optimum(h, PRESET, work).trace}
        for f in PRESET.mpc_forecasts:
            with np.load(experiment._mpc_path(h, f, PRESET, work)) as z:
                traces[f"mpc_{f}"] = {"t_outlet_c": z["t_outlet_c"]}
        for c, trace in traces.items():
            expected[(h, c, "0")] = int(np.sum((draws[h] > 0) & (trace["t_outlet_c"] < t_min)))
    assert sorted((work / experiment.OPTIMUM_DIR).iterdir()) == cached
    got = {(r["house"], r["controller"], r["run"]): int(r["comfort_violations"]) for r in rows
           if r["controller"] != "optimum_bound"}
    assert got == expected
    assert any(expected.values()), "no cold draw anywhere: this test could not fail"


def test_a_constructed_run_gives_its_comfort_violations_to_runs_csv():
    """Draws at steps 1, 2, 4, 5; outlet below 45 C at 1 and 4 only (45.0 itself is no violation)."""
    from ewh_sim.comfort import ComfortBand
    from ewh_sim.household import HouseholdData
    from ewh_sim.tank import TankParams

    house = HouseholdData("h", 1_600_000_200.0 - 1_600_000_200.0 % 900, np.zeros(6), np.full(6, 300.0),
                          [0.0, 10.0, 10.0, 0.0, 5.0, 5.0])
    trace = {"t_backup_c": np.array([30.0, 50.0, 50.0, 30.0, 50.0, 50.0]), "u": np.zeros(6),
             "p_ewh_w": np.zeros(6), "t_outlet_c": np.array([np.nan, 40.0, 50.0, np.nan, 44.99, 45.0])}
    summary = experiment.run_metrics(house, trace, ComfortBand(), TariffParams(), TankParams())
    assert experiment.csv_row("h", "hc", 0, "", summary)["comfort_violations"] == 2


def _table_cell(report: str, house: str, controller: str, column: int) -> float:
    """The mean (before any ±) in `column` of the metrics table row of (house, controller)."""
    line = next(row for row in report.splitlines() if row.startswith(f"| {house} | {controller} |"))
    return float(line.split("|")[column + 1].split("±")[0])


def test_report_tables_are_the_csv_means(grid):
    out, _, rows = grid
    report = (out / "report.md").read_text()
    frame = pd.DataFrame(rows)
    for col in ("mmp_kw", "bill_eur", "self_consumption_ratio"):
        frame[col] = pd.to_numeric(frame[col])   # "" (the optimum_bound row's) is nan
    expert = frame[frame.controller == "expert_ppo"]
    assert _table_cell(report, "house1", "expert PPO", 3) == round(
        expert[expert.house == "house1"].mmp_kw.mean(), 3)
    assert _table_cell(report, "mean", "expert PPO", 5) == round(expert.bill_eur.mean(), 2)
    # the RBC row is each house's t_RBC of lowest bill
    rbc = frame[frame.controller.str.startswith("rbc")]
    best = rbc.loc[rbc[rbc.house == "house2"].bill_eur.idxmin()]
    assert _table_cell(report, "house2", f"RBC (t_RBC = {best.controller[3:]} h)", 5) == round(
        best.bill_eur, 2)
    hc = frame[frame.controller == "hc"].set_index("house").bill_eur
    change = np.mean([100 * (expert[expert.house == h].bill_eur.mean() - hc[h]) / hc[h]
                      for h in PRESET.houses])
    line = next(row for row in report.splitlines() if row.startswith("| bill | HC |"))
    assert float(line.split("|")[-3]) == round(change, 2)
    assert line.split("|")[-2].strip() == "-14.51"
    # the greedy table: the expert's greedy rows' mean bill over runs on house1
    greedy = frame[(frame.controller == "expert_ppo_greedy") & (frame.house == "house1")]
    section = report[report.index("## Stochastic vs greedy"):]
    line = next(row for row in section.splitlines() if row.startswith("| house1 | expert PPO | 2 | "))
    assert float(line.split("|")[6].split("±")[0]) == round(greedy.bill_eur.mean(), 2)


def test_captured_share_table_is_computed_from_the_csv(grid):
    out, _, rows = grid
    report = (out / "report.md").read_text()
    frame = pd.DataFrame(rows)
    bill = {(r.house, r.controller): float(r.bill_eur) for r in frame.itertuples()}
    mmp = {(r.house, r.controller): float(r.mmp_kw) for r in frame.itertuples() if r.mmp_kw != ""}
    section = report[report.index("## Share of the HC -> optimum saving captured"):]
    header = next(row for row in section.splitlines() if row.startswith("| house |"))
    columns = [c.strip() for c in header.split("|")[1:-1]]
    shares = []
    for h in PRESET.houses:
        line = next(row for row in section.splitlines() if row.startswith(f"| {h} |"))
        cells = [c.strip() for c in line.split("|")[1:-1]]
        for metric, values in (("bill", bill), ("MMP", mmp)):
            gap = values[(h, "hc")] - values[(h, "optimum")]
            cell = cells[columns.index(f"MPC persistence {metric}")]
            if gap <= 0:  # the optimum saves nothing (a short window's peak is HC's too): undefined
                assert cell == "–", (h, metric, cell)
                continue
            share = (values[(h, "hc")] - values[(h, "mpc_persistence")]) / gap
            assert float(cell) == round(100 * share)
            if metric == "bill":
                shares.append(share)
    mean = next(row for row in section.splitlines() if row.startswith("| mean |"))
    assert float([c.strip() for c in mean.split("|")[1:-1]][columns.index("MPC persistence bill")]) == round(
        100 * np.mean(shares))
    # the optimum's bound is the row below every controller's bill on its house (ROS-free check)
    assert all(bill[(h, "optimum_bound")] <= bill[(h, "optimum")] for h in PRESET.houses)


def _fingerprints(work: Path) -> dict[str, tuple[int, str]]:
    return {str(p.relative_to(work)): (p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(work.rglob("*"))
            if p.is_file() and p.name not in ("config.json", "wall_s.json")}  # rewritten every run


def test_rerun_resumes_without_retraining(grid, tmp_path):
    out, work, _ = grid
    before = _fingerprints(work)
    assert any(name.endswith("final.safetensors") for name in before)
    experiment.run_grid("quick", tmp_path, work, jobs=2)
    assert _fingerprints(work) == before
    assert len(json.loads((work / "wall_s.json").read_text())) == 2  # both invocations timed
    assert (tmp_path / "runs.csv").read_bytes() == (out / "runs.csv").read_bytes()


def test_work_dir_of_another_configuration_is_refused(grid, tmp_path):
    _, work, _ = grid
    config = json.loads((work / "config.json").read_text())
    config["grid"]["pretrain_years"] = 1.0
    stored = json.dumps(config, indent=1)
    (tmp_path / "config.json").write_text(stored)
    with pytest.raises(SystemExit, match=re.escape(f"{tmp_path / 'config.json'} was written by "
                                                   "another grid configuration")):
        experiment.run_grid("quick", tmp_path / "report", tmp_path, jobs=2)
    assert (tmp_path / "config.json").read_text() == stored
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json"]


def test_a_work_dir_of_other_solver_settings_is_reused(grid, tmp_path):
    """The optimum's settings are left to its own cache key (a changed setting re-solves that
    house): the work folder is not refused, and its config.json then records today's settings."""
    out, work, _ = grid
    shutil.copytree(work, tmp_path / "work")
    stored = tmp_path / "work" / "config.json"
    config = json.loads(stored.read_text())
    config["optimum"]["commit_steps"] += 1
    stored.write_text(json.dumps(config, indent=1))
    experiment.run_grid("quick", tmp_path / "report", tmp_path / "work", jobs=2)
    assert json.loads(stored.read_text())["optimum"] == json.loads((work / "config.json").read_text())["optimum"]
    assert (tmp_path / "report" / "runs.csv").read_bytes() == (out / "runs.csv").read_bytes()


def test_a_cached_training_of_other_options_is_refused_by_name(grid, tmp_path, monkeypatch):
    """A change to one actor's PPOConfig (here the shipped learner's floor) does not reuse its
    cached run: the grid names the run folder to remove; the unchanged config reuses it."""
    _, work, _ = grid
    shutil.copytree(work / "train" / "shipped", tmp_path / "train" / "shipped")
    assert experiment._train_job("shipped", PRESET, str(tmp_path), None) == str(tmp_path / "train" / "shipped")
    shipped = experiment.ACTORS["shipped"]
    monkeypatch.setitem(experiment.ACTORS, "shipped",
                        {**shipped, "comfort_floor_peak_hours": shipped.get("comfort_floor_peak_hours", 0) + 1})
    with pytest.raises(CheckpointError, match=r"comfort_floor_peak_hours.*remove .*train/shipped to train it again"):
        experiment._train_job("shipped", PRESET, str(tmp_path), None)


# --- The grid on Ray -----------------------------------------------------------------------

ROOT = Path(__file__).resolve().parents[1]
TIMING = {"solve_cpu_s", "decision_cpu_ms_median", "decision_cpu_ms_p99"}  # CPU seconds: vary


def rows_without_timing(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(f)]


def processes_with(marker: str) -> dict[int, str]:
    """pid -> title of every process whose environment holds `marker` (Ray's daemons and
    workers inherit the test's private temp folder in TMPDIR / RAY_TMPDIR)."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if marker.encode() in (entry / "environ").read_bytes():
                found[int(entry.name)] = (entry / "cmdline").read_bytes().split(b"\0")[0].decode()
        except OSError:  # gone, or not ours
            continue
    return found


LOOPBACK = ("0100007F", "00000000000000000000000001000000", "0000000000000000FFFF00000100007F")


def listening_beyond_loopback(pids) -> list[str]:
    """TCP sockets of `pids` that listen on an address other than 127.0.0.1 / ::1."""
    inodes = set()
    for pid in pids:
        try:
            inodes |= {os.readlink(fd)[8:-1] for fd in Path(f"/proc/{pid}/fd").iterdir()
                       if os.readlink(fd).startswith("socket:[")}
        except OSError:  # gone
            continue
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            cols = line.split()
            address, state, inode = cols[1], cols[3], cols[9]
            if state == "0A" and inode in inodes and address.split(":")[0] not in LOOPBACK:
                found.append(address)
    return found


def wait_until(predicate, timeout_s: float, what: str, proc: subprocess.Popen, log: Path):
    """Poll `predicate` until it returns something true; fail if `proc` exits first."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if result := predicate():
            return result
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"the grid exited ({proc.returncode}) before {what}:\n{log.read_text()[-3000:]}")
        time.sleep(0.2)
    pytest.fail(f"timed out after {timeout_s:g} s waiting for {what}")


def fingerprints(paths: list[Path]) -> dict[Path, tuple[int, bytes]]:
    return {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in paths}


def test_ray_grid_through_ctrl_c_resume_and_a_killed_worker_gives_the_local_rows(quick_grid, tmp_path,
                                                                                  monkeypatch):
    local_out, local_work, _ = quick_grid
    work = tmp_path / "work"
    shutil.copytree(local_work / experiment.OPTIMUM_DIR, work / experiment.OPTIMUM_DIR)
    ray_tmp = tempfile.mkdtemp(prefix="rg", dir="/tmp")  # short: Ray's socket paths have 107 bytes
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env["TMPDIR"] = ray_tmp

    def grid(out: str, *extra: str) -> tuple[subprocess.Popen, Path]:
        log = tmp_path / f"{out}.log"
        cmd = [sys.executable, "-m", "ewh_control.experiment.grid", "--preset", "quick", "--executor", "ray",
               "--jobs", "2", "--work", str(work), "--out", str(tmp_path / out), *extra]
        with open(log, "w") as f:  # its own session: Ctrl-C signals a terminal's whole foreground group
            return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=f, stderr=subprocess.STDOUT,
                                    start_new_session=True), log

    procs, cluster = [], None
    try:
        # 1. A local Ray instance; Ctrl-C once the baselines are done, the trainers still at work.
        first, log = grid("out1")
        procs.append(first)
        baselines = lambda: list(work.glob("baselines-*.npz"))  # noqa: E731
        # the baselines take seconds, the trainers (started beside them) tens of seconds
        wait_until(baselines, 600, "the baselines", first, log)
        finished = fingerprints(baselines())
        ours = processes_with(ray_tmp)
        assert any(title.startswith("ray::") for title in ours.values())
        assert listening_beyond_loopback(ours) == []
        os.killpg(first.pid, signal.SIGINT)
        assert first.wait(timeout=120) == 130, log.read_text()[-3000:]
        text = log.read_text()
        assert "interrupted" in text and "Traceback" not in text, text[-3000:]
        wait_until(lambda: not processes_with(ray_tmp), 60, "Ray's processes to end", None, log)
        assert [p for p in os.listdir(ray_tmp) if p.startswith("ewh-ray-")] == []  # its session folder too

        # 2. Resume on a simulated cluster of two 1-CPU nodes; SIGKILL a worker mid-training.
        from ray.cluster_utils import Cluster

        monkeypatch.setenv("RAY_TMPDIR", ray_tmp)  # the cluster's session folder, and our marker
        node = {"num_cpus": 1, "node_ip_address": "127.0.0.1"}
        cluster = Cluster(initialize_head=True, head_node_args={**node, "include_dashboard": False})
        cluster.add_node(**node)
        cluster.wait_for_nodes()
        second, log = grid("out2", "--address", cluster.address)
        procs.append(second)

        def trainer() -> int | None:
            return next((pid for pid, title in processes_with(ray_tmp).items() if title == "ray::_train_job"), None)

        victim = wait_until(trainer, 600, "a worker running a training job", second, log)
        assert listening_beyond_loopback(processes_with(ray_tmp)) == []
        os.kill(victim, signal.SIGKILL)
        assert second.wait(timeout=1200) == 0, log.read_text()[-3000:]  # Ray ran that task again
        assert victim not in processes_with(ray_tmp)

        assert rows_without_timing(tmp_path / "out2" / "runs.csv") == rows_without_timing(local_out / "runs.csv")
        assert fingerprints(list(finished)) == finished  # what the first run finished was reused
    finally:
        for proc in procs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        if cluster is not None:
            cluster.shutdown()
        for pid in processes_with(ray_tmp):
            os.kill(pid, signal.SIGKILL)
        shutil.rmtree(ray_tmp, ignore_errors=True)


def test_the_grid_proves_the_lp_bound_alone_on_held_out_houses(tmp_path):
    """Issue #24's CPU budget: a held-out house's optimum skips the block MILPs of its bound (its
    rows need the schedule only); a test house keeps the Lagrangian bound. The preset's own
    optimum settings reach the solver of both."""
    preset = experiment.Preset(seeds=(0,), houses=("house1",), pretrain_years=1.0, days=1, heldout=("heldout1",),
                               optimum_settings=(("bound_refine_blocks", 0),))
    test_house = experiment._house_optimum("house1", preset, tmp_path)
    held_out = experiment._house_optimum("heldout1", preset, tmp_path)
    assert "lagrangian_eur" in test_house.bound_detail
    assert set(held_out.bound_detail) == {"lp_eur", "min_peaks_kw"}
    assert held_out.bound_detail["lp_eur"] == held_out.bound_eur <= held_out.realised_eur
    stored = [json.loads(p.read_text())["settings"] for p in (tmp_path / experiment.OPTIMUM_DIR).rglob("*.json")]
    assert [s["bound_refine_blocks"] for s in stored] == [0, 0]
    assert sorted(s["block_bound"] for s in stored) == [False, True]
