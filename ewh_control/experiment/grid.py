"""The paper's experiment (Sec. 3) in one command: pre-train, test, baselines, CSV and report.

    python -m ewh_control.experiment.grid                          # the full grid, report in docs/experiment
    python -m ewh_control.experiment.grid --preset quick --out runs/quick-report   # a quick look

Grid (preset `full`, the paper's): PPO with the non-expert (fc) and the expert actor, one agent per
seed pre-trained `pretrain_years` (15) on the `training` year, then one online test year on each
test house (10 seeds x 5 houses, the trainer's test phase); the project's shipped learner
(ACTORS["shipped"]) the same way on the test houses and the held-out ones (`Preset.heldout`);
HC and RBC with t_RBC in {10, 11, 12, 13} h on every house (deterministic: one run each); the
yardsticks on every house: the
perfect-foresight optimum (realised and its proven bound, ewh_control.planning.optimum, cached
in WORK/optimum by a hash of its inputs; on the held-out houses the year LP's bound alone) and
the MPC controller with each PV forecast of `mpc_forecasts`. Every run is metered by the tariff
monitor's TariffMeter (capacity price 47.78 EUR/kW) and summarised by simulation.summarize, the
launcher's own summary, so a number here means what it means after `make run`. Every job
records its process CPU (grid_cpu: the report's goal L5, issue #24's CPU budget).

Work (checkpoints, per-step traces) goes to WORK (default runs/experiment-PRESET); the report
folder OUT gets runs.csv, config.json, versions.json, report.md and the figures. The grid's
independent jobs (a training per actor, the baselines, an optimum and an MPC run per house) run
in `--jobs` worker processes (`--executor local`) or as Ray tasks (`--executor ray`, on a local
Ray instance or the cluster at `--address`; ewh_control.experiment.executor), the same job
functions either way, so both give the same runs.csv; one bar counts the jobs done. An
interrupted grid (Ctrl-C: exit status 130) resumes from the trainers' checkpoints and skips what
is finished.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import sys
import time
from dataclasses import MISSING, asdict, dataclass, fields
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ewh_control.atomic import write_atomically
from ewh_control.control.rules import HysteresisController, RuleBasedController
from ewh_control.experiment.executor import EXECUTORS, ExecutorError, make_executor
from ewh_control.experiment.versions import software_versions
from ewh_control.learning.checkpoint import CheckpointError, load_checkpoint
from ewh_control.learning.config import SHIPPED_LEVERS
from ewh_control.learning.env import TRACE_FIELDS, EWHVecEnv, run_controllers
from ewh_control.learning.mdp import reward_kw
from ewh_control.learning.ppo import PPOConfig
from ewh_control.learning.train import FINAL, PRETRAINED, Progress, RunSpec, check_finished_run, train
from ewh_control.planning.mpc import MPC_SOURCES, MPCController
from ewh_control.planning.optimum import SOLVER_DEFAULTS
from ewh_control.scoring.summary import summarize_arrays
from ewh_sim.comfort import ComfortBand
from ewh_sim.datasets import HELDOUT_HOUSES, builtin_house
from ewh_sim.household import HouseholdData
from ewh_sim.tank import TankParams
from tariff_monitor.tariff import TariffParams

ACTORS = {  # controller name in the report -> its PPOConfig fields (its run folder: WORK/train/<run_dir>)
    "ppo": {"actor": "fc"},               # the paper's non-expert actor, Eq. 4, 7, 16 as written
    "expert_ppo": {"actor": "expert"},    # the paper's expert actor
    "shipped": SHIPPED_LEVERS,            # the project's learner (issue #24), what the agent ships
}
RUN_DIRS = {"ppo": "fc", "expert_ppo": "expert", "shipped": "shipped"}
ON_HELDOUT = ("shipped",)  # the actors also tested on the held-out houses (the paper's stay on theirs)
GREEDY = "_greedy"  # controller suffix of a PPO row whose pre-trained actor acted greedily, unlearning
OPTIMUM_DIR = "optimum"  # the optimum's cache in the work folder
INTERRUPTED = 130  # exit status after Ctrl-C (128 + SIGINT, the launcher's too)


@dataclass(frozen=True)
class Preset:
    """The grid's size; the PPO hyper-parameters are PPOConfig's defaults (see config.json)."""

    seeds: tuple[int, ...]
    houses: tuple[str, ...]
    pretrain_years: float
    days: int | None = None  # cut every house (and the training set) to its first days
    t_rbc_h: tuple[float, ...] = (10.0, 11.0, 12.0, 13.0)
    # one MPC run per PV forecast (mpc.PV_FORECASTS): persistence, the one any installation has;
    # clearsky (within 1 % of its bill over 28 days) and perfect (an oracle) would each add five
    # house-years of LPs, ~12 min of CPU, to a grid whose PPO part is ~11 (docs/planning.md)
    mpc_forecasts: tuple[str, ...] = ("persistence",)
    optimum: bool = True  # the perfect-foresight optimum and its bound
    # solve_house settings over its defaults, e.g. the quick look's bound solves no block again
    optimum_settings: tuple[tuple[str, object], ...] = ()
    # Houses no tuning choice ever saw (issue #24): the shipped learner and every baseline and
    # yardstick run there too; the paper's actors stay on `houses`.
    heldout: tuple[str, ...] = ()

    @property
    def all_houses(self) -> tuple[str, ...]:
        return self.houses + self.heldout

    def test_houses(self, controller: str) -> tuple[str, ...]:
        return self.all_houses if controller in ON_HELDOUT else self.houses


PRESETS = {
    "full": Preset(seeds=tuple(range(10)), houses=tuple(f"house{i}" for i in range(1, 6)),
                   pretrain_years=15.0, heldout=HELDOUT_HOUSES),
    # Two seeds, two houses, four weeks pre-trained 8 times, for a quick look and the test suite
    # (the numbers mean little): its optimum plans once, unpolished, on 2-s bound blocks (70 s).
    "quick": Preset(seeds=(0, 1), houses=("house1", "house2"), pretrain_years=8.0, days=28,
                    optimum_settings=(("bound_refine_blocks", 0), ("bound_time_limit_s", 2.0),
                                      ("second_margin_c", None), ("polish_time_limit_s", None))),
}


def _controllers(preset: Preset) -> list[tuple[str, object]]:
    """The deterministic baselines: HC and one RBC per t_RBC."""
    return ([("hc", HysteresisController())]
            + [(f"rbc{t:g}", RuleBasedController(t_rbc_h=t)) for t in preset.t_rbc_h])


# --- Baselines: HC and RBC, all houses in one vectorised env -------------------------------

def baseline_traces(houses: list[HouseholdData], preset: Preset, band: ComfortBand) -> dict:
    """TRACE_FIELDS per (house, baseline), every pair stepped at once through EWHVecEnv."""
    pairs = [(h, name, ctrl) for h in houses for name, ctrl in _controllers(preset)]
    env = EWHVecEnv([h for h, _, _ in pairs], band=band)
    out = run_controllers(env, [ctrl for _, _, ctrl in pairs], env.n_steps)
    return {(h.name, name): {f: out[f][i] for f in TRACE_FIELDS} for i, (h, name, _) in enumerate(pairs)}


# --- Metrics of one run -----------------------------------------------------------------------

def run_metrics(house: HouseholdData, trace: dict[str, np.ndarray], band: ComfortBand,
                tariff: TariffParams, tank: TankParams) -> dict:
    """The launcher's summary (simulation.summarize) of one test year from its per-step arrays."""
    summary = summarize_arrays(house, trace, band, tariff, tank)
    p_w, load_w, pv_w = (np.asarray(a, dtype=float) for a in (trace["p_ewh_w"], house.load_w, house.pv_w))
    summary["mean_reward_kw"] = float(reward_kw(p_w, load_w, pv_w).mean())
    return summary


def csv_row(house: str, controller: str, run: int, seed: int | str, summary: dict,
            pretrain_reward_kw: float | str = "") -> dict:
    """One line of runs.csv (units in the column names)."""
    bill = summary["bill_eur"]
    row = {"house": house, "controller": controller, "run": run, "seed": seed,
           "mmp_kw": summary["mmp_kw"]}
    row.update({f"peak_kw_{month}": peak for month, peak in summary["monthly_peaks_kw"]})
    row.update({
        "ewh_kwh": summary["ewh_kwh"], "load_kwh": summary["load_kwh"], "pv_kwh": summary["pv_kwh"],
        "offtake_kwh": summary["offtake_kwh"], "injection_kwh": summary["injection_kwh"],
        "ewh_self_consumed_kwh": summary["self_consumed_kwh"],
        "self_consumption_ratio": summary["self_consumption_ratio"],
        "bill_eur": bill["total_eur"], "energy_eur": bill["energy_eur"],
        "capacity_eur": bill["capacity_eur"], "energy_tax_eur": bill["energy_tax_eur"],
        "fixed_tax_eur": bill["fixed_tax_eur"],
        "comfort_violations": summary["comfort_violations"],
        "cold_tap_l": summary["cold_tap_l"],
        "pretrain_final_year_reward_kw": pretrain_reward_kw,
        "test_mean_reward_kw": summary["mean_reward_kw"],
    })
    return row


# --- Jobs (each runs in a worker process) ----------------------------------------------------

def actor_config(controller: str, preset: Preset) -> PPOConfig:
    return PPOConfig(**ACTORS[controller], pretrain_years=preset.pretrain_years)


def _train_job(controller: str, preset: Preset, work: str, position: int | None) -> str:
    """Every seed of one actor, pre-trained and tested in one vectorised batch (the trainer's);
    its own bar at terminal line `position`, none when None (a Ray worker's, not the driver's)."""
    run_dir = Path(work) / "train" / RUN_DIRS[controller]
    cfg = actor_config(controller, preset)
    spec = RunSpec(run_dir=str(run_dir), seeds=preset.seeds, test_houses=preset.test_houses(controller),
                   days=preset.days)
    if (run_dir / "results.json").exists():  # cached: only if trained as this grid would train it
        check_finished_run(run_dir, cfg, spec, hint=f"remove {run_dir} to train it again")
    else:
        progress = Progress(enabled=position is not None, position=position or 0,
                            label=f"{RUN_DIRS[controller]} ")
        teacher = _house_optimum(spec.train_house, preset, work).u if cfg.teacher_epochs > 0 else None
        train(cfg, spec, progress=progress, teacher_schedule=teacher)
    return str(run_dir)


def _baseline_path(preset: Preset, work: Path) -> Path:
    """WORK/baselines-<key>.npz, keyed by the houses, days and t_RBC it holds."""
    import hashlib

    key = hashlib.sha256(json.dumps([preset.all_houses, preset.days, preset.t_rbc_h]).encode()).hexdigest()[:12]
    return work / f"baselines-{key}.npz"


def _baseline_job(preset: Preset, work: str) -> str:
    path = _baseline_path(preset, Path(work))
    if not path.exists():
        started = time.process_time()
        houses = [builtin_house(h, days=preset.days) for h in preset.all_houses]
        traces = baseline_traces(houses, preset, ComfortBand())
        buf = io.BytesIO()
        np.savez(buf, job_cpu_s=time.process_time() - started,
                 **{f"{h}.{c}.{f}": v for (h, c), tr in traces.items() for f, v in tr.items()})
        write_atomically(path, buf.getvalue())
    return str(path)


def _optimum_job(house: str, preset: Preset, work: str) -> str:
    _house_optimum(house, preset, work)
    return house


def _house_optimum(house: str, preset: Preset, work: str | Path):
    """The house's optimum from the cache WORK/optimum, solved into it when its key is not there
    (the yardstick rows, and the teacher's schedule of the training house). A held-out house's
    rows need the schedule only (the captured shares): its bound is the year LP's, without the
    block MILPs that take ~90 % of a house-year's CPU (issue #24's CPU budget)."""
    from ewh_control.planning.optimum import solve_cached

    settings = dict(preset.optimum_settings, **({"block_bound": False} if house in preset.heldout else {}))
    return solve_cached(builtin_house(house, days=preset.days), Path(work) / OPTIMUM_DIR, **settings)


class _Timed:
    """A controller whose act() calls are timed (process CPU seconds, one per decision)."""

    def __init__(self, controller) -> None:
        self.controller, self.cpu_s = controller, []

    def act(self, obs) -> int:
        started = time.process_time()
        u = self.controller.act(obs)
        self.cpu_s.append(time.process_time() - started)
        return u


def _mpc_controller(house: str, forecast: str) -> MPCController:
    return MPCController(pv_forecast=forecast, house=house, band=ComfortBand(), tank=TankParams())


def _mpc_path(house: str, forecast: str, preset: Preset, work: Path) -> Path:
    """WORK/mpc/<house>.<forecast>-<key>.npz, keyed as the optimum's cache (data, parameters,
    planning source), so a changed controller runs again and an unchanged one never does."""
    from ewh_control.planning.optimum import cache_key

    ctrl = _mpc_controller(house, forecast)
    settings = {"mpc": {f.name: getattr(ctrl, f.name) for f in fields(ctrl) if f.name not in ("band", "tank")}}
    key = cache_key(builtin_house(house, days=preset.days), ctrl.tank, ctrl.band, TariffParams(), settings, MPC_SOURCES)
    return Path(work) / "mpc" / f"{house}.{forecast}-{key}.npz"


def _mpc_job(house: str, forecast: str, preset: Preset, work: str) -> str:
    """MPC with one PV forecast on one house: its trace, decision CPU times and failed plans."""
    path = _mpc_path(house, forecast, preset, Path(work))
    if not path.exists():
        started = time.process_time()
        data = builtin_house(house, days=preset.days)
        timed = _Timed(_mpc_controller(house, forecast))
        env = EWHVecEnv([data], tank=timed.controller.tank, band=timed.controller.band)
        trace = run_controllers(env, [timed], env.n_steps)
        buf = io.BytesIO()
        np.savez(buf, decision_cpu_s=np.array(timed.cpu_s), failed_plans=timed.controller.failed_plans,
                 job_cpu_s=time.process_time() - started, **{f: trace[f][0] for f in TRACE_FIELDS})
        write_atomically(path, buf.getvalue())
    return str(path)


# --- Collecting the grid --------------------------------------------------------------------

def _ppo_runs(run_dir: Path, preset: Preset):
    """(house, run, seed, trace, greedy trace, pretrain final-year reward) of every test-phase
    agent; the greedy trace (the pre-trained actor acting greedily, without learning) is None in
    a run directory written before the trainer recorded it."""
    results = json.loads((run_dir / "results.json").read_text())
    tensors, meta = load_checkpoint(run_dir / FINAL)
    missing = [f"trace.{f}" for f in TRACE_FIELDS if f"trace.{f}" not in tensors]
    missing += ["agents[].pretrained_agent"] * any("pretrained_agent" not in a for a in meta["agents"])
    if meta["phase"] != "test" or missing:
        raise CheckpointError(f"{run_dir / FINAL}: not the final file of a finished run (phase "
                              f"{meta['phase']!r}{', no ' + ', '.join(missing) if missing else ''})")
    pretrain_last = results["pretrain_mean_reward_kw_last_year"]
    envs_per_agent = len(tensors["trace.p_ewh_w"]) // len(meta["agents"])
    for j, agent in enumerate(meta["agents"]):
        row = j * envs_per_agent
        trace = {f: tensors[f"trace.{f}"][row].numpy() for f in TRACE_FIELDS}
        greedy = ({f: tensors[f"greedy.{f}"][row].numpy() for f in TRACE_FIELDS}
                  if "greedy.p_ewh_w" in tensors else None)
        run = preset.seeds.index(agent["seed"])
        yield (agent["house"], run, agent["seed"], trace, greedy,
               pretrain_last[agent["pretrained_agent"]])


def learning_curves(work: Path) -> dict[str, dict[str, np.ndarray]]:
    """Per PPO controller, pre-training's per-update mean reward [kW] and policy entropy, (updates,
    seeds), and the simulated years at each update's end (the trainer's pretrained.safetensors)."""
    out = {}
    for controller in ACTORS:
        tensors, meta = load_checkpoint(work / "train" / RUN_DIRS[controller] / PRETRAINED)
        reward = tensors["reward_history"].numpy()
        steps_per_year = meta["steps_done"] / meta["config"]["pretrain_years"]
        steps = np.minimum(np.arange(1, len(reward) + 1) * meta["config"]["rollout_steps"],
                           meta["steps_done"])
        out[controller] = {"years": steps / steps_per_year, "reward_kw": reward,
                           "entropy": tensors["stats.entropy"].numpy()}
    return out


def collect_grid(preset: Preset, work: Path, band: ComfortBand, tariff: TariffParams,
                 tank: TankParams) -> tuple[list[dict], dict]:
    """runs.csv rows of the whole grid and the run-0 traces the figures plot."""
    houses = {h: builtin_house(h, days=preset.days) for h in preset.all_houses}
    rows, traces = [], {}
    with np.load(_baseline_path(preset, work)) as z:
        for h in preset.all_houses:
            for name, _ in _controllers(preset):
                trace = {f: z[f"{h}.{name}.{f}"] for f in TRACE_FIELDS}
                rows.append(csv_row(h, name, 0, "", run_metrics(houses[h], trace, band, tariff, tank)))
                traces[(h, name)] = trace
    for controller in ACTORS:
        for h, run, seed, trace, greedy, pre in _ppo_runs(work / "train" / RUN_DIRS[controller], preset):
            rows.append(csv_row(h, controller, run, seed,
                                run_metrics(houses[h], trace, band, tariff, tank), pre))
            if greedy is not None:
                rows.append(csv_row(h, controller + GREEDY, run, seed,
                                    run_metrics(houses[h], greedy, band, tariff, tank), pre))
            if run == 0:
                traces[(h, controller)] = trace
    yard_rows, yard_traces = collect_yardsticks(preset, work, houses, band, tariff, tank)
    return rows + yard_rows, {**traces, **yard_traces}


def collect_yardsticks(preset: Preset, work: Path, houses: dict[str, HouseholdData], band: ComfortBand,
                       tariff: TariffParams, tank: TankParams) -> tuple[list[dict], dict]:
    """Rows `optimum` (realised), `optimum_bound` (bill_eur only: the proven lower bound, its
    solver time in solve_cpu_s; test houses only) and `mpc_<forecast>` (decision CPU time median
    and p99)."""
    rows, traces = [], {}
    for h in preset.all_houses:
        if preset.optimum:
            result = _house_optimum(h, preset, work)
            row = csv_row(h, "optimum", 0, "", run_metrics(houses[h], result.trace, band, tariff, tank))
            rows.append({**row, "solve_cpu_s": result.cpu_s})
            if h not in preset.heldout:  # there the year LP's bound alone (_house_optimum)
                rows.append({"house": h, "controller": "optimum_bound", "run": 0, "seed": "",
                             "bill_eur": result.bound_eur, "solve_cpu_s": result.cpu_s})
            traces[(h, "optimum")] = result.trace
        for forecast in preset.mpc_forecasts:
            with np.load(_mpc_path(h, forecast, preset, work)) as z:
                trace = {f: z[f] for f in TRACE_FIELDS}
                cpu_ms = 1000.0 * z["decision_cpu_s"]
                failed = int(z["failed_plans"])
            row = csv_row(h, f"mpc_{forecast}", 0, "", run_metrics(houses[h], trace, band, tariff, tank))
            rows.append({**row, "decision_cpu_ms_median": float(np.median(cpu_ms)),
                         "decision_cpu_ms_p99": float(np.percentile(cpu_ms, 99)),
                         "mpc_failed_plans": failed})
            traces[(h, f"mpc_{forecast}")] = trace
    return rows, traces


def grid_cpu(preset: Preset, work: Path) -> list[dict]:
    """Process CPU seconds of each job, as measured by the run that computed it (a cached result
    keeps its figure; None where it was computed before the grid measured it), with its part:
    `paper` (the grid before issue #24: the baselines, the paper's actors, the yardsticks on the
    test houses) or `issue24` (the shipped learner, the yardsticks on the held-out houses). A
    training counts its finishing invocation (`resumed`: an earlier one's share is missing)."""
    def part(house: str) -> str:
        return "paper" if house in preset.houses else "issue24"

    with np.load(_baseline_path(preset, work)) as z:
        jobs = [{"job": "baselines (HC, RBC; every house)", "part": "paper",
                 "cpu_s": float(z["job_cpu_s"]) if "job_cpu_s" in z.files else None}]
    for controller in ACTORS:
        cpu = json.loads((work / "train" / RUN_DIRS[controller] / "results.json").read_text()).get("cpu_s")
        jobs.append({"job": f"training {controller}", "part": "issue24" if controller in ON_HELDOUT else "paper",
                     "cpu_s": cpu["finishing_invocation"] if cpu else None,
                     "resumed": bool(cpu and cpu["resumed"])})
    for h in preset.all_houses:
        if preset.optimum:
            jobs.append({"job": "optimum", "house": h, "part": part(h),
                         "cpu_s": _house_optimum(h, preset, work).cpu_s})
        for forecast in preset.mpc_forecasts:
            with np.load(_mpc_path(h, forecast, preset, work)) as z:
                jobs.append({"job": f"mpc_{forecast}", "house": h, "part": part(h),
                             "cpu_s": float(z["job_cpu_s"]) if "job_cpu_s" in z.files else None})
    return jobs


def write_csv(path: Path, rows: list[dict]) -> None:
    columns = list(dict.fromkeys(k for row in rows for k in row))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_atomically(path, buf.getvalue())


def grid_config(preset_name: str, preset: Preset, band: ComfortBand, tariff: TariffParams,
                tank: TankParams) -> dict:
    return {"preset": preset_name, "grid": {k: v for k, v in asdict(preset).items() if k != "optimum_settings"},
            "ppo": {c: asdict(actor_config(c, preset)) for c in ACTORS},
            "band": asdict(band), "tariff": asdict(tariff), "tank": asdict(tank),
            "train_house": "training", "forecast": "perfect",
            "optimum": {**SOLVER_DEFAULTS, **dict(preset.optimum_settings)},
            "mpc": {f.name: f.default for f in fields(MPCController)   # band, tank: the grid's own
                    if f.name not in ("pv_forecast", "house") and f.default is not MISSING}}


def grid_jobs(preset: Preset, work: str, trainer_bars: bool) -> list[tuple]:
    """(job function, args) of every independent piece of the grid: the baselines (seconds)
    first, then the longest. One training per actor, not per seed: the trainer steps every seed
    in one batch, and a seed trained alone ends elsewhere (docs/scale.md)."""
    jobs = [(_baseline_job, preset, work)]
    jobs += [(_train_job, c, preset, work, i + 1 if trainer_bars else None) for i, c in enumerate(ACTORS)]
    jobs += [(_optimum_job, h, preset, work) for h in preset.all_houses if preset.optimum]
    jobs += [(_mpc_job, h, f, preset, work) for h in preset.all_houses for f in preset.mpc_forecasts]
    return jobs


def run_jobs(preset: Preset, work: Path, jobs: int, executor: str, address: str | None) -> None:
    """Every job of the grid on `executor`, one bar (jobs done of all) on this process's stderr;
    with the local executor the trainers' own bars go below it, Ray's workers print none."""
    pieces = grid_jobs(preset, str(work.resolve()), trainer_bars=executor == "local")
    with make_executor(executor, jobs, address) as pool, \
            tqdm(total=len(pieces), desc="grid", unit="job", position=0, dynamic_ncols=True) as bar:
        for fn, *args in pieces:
            pool.submit(fn, *args)
        for _ in pool.as_completed():
            bar.update()


def run_grid(preset_name: str, out: Path, work: Path, jobs: int = 2, executor: str = "local",
             address: str | None = None) -> dict:
    """Run (or resume) the grid on `executor` (EXECUTORS) and write the report folder; returns
    the timings. `jobs`: worker processes, or the CPUs of a local Ray instance."""
    preset = PRESETS[preset_name]
    band, tariff, tank = ComfortBand(), TariffParams(), TankParams()
    work.mkdir(parents=True, exist_ok=True)
    config = grid_config(preset_name, preset, band, tariff, tank)
    stored = work / "config.json"
    own = ("ppo", "optimum")   # each cached training / optimum checks its own (_train_job, cache_key)
    if stored.exists() and {k: v for k, v in json.loads(stored.read_text()).items() if k not in own} != \
            {k: v for k, v in json.loads(json.dumps(config)).items() if k not in own}:
        raise SystemExit(f"error: {stored} was written by another grid configuration; "
                         f"use another --work directory or delete it")
    write_atomically(stored, json.dumps(config, indent=1))
    versions = software_versions()  # the code that runs, before anything (e.g. this report) changes
    t0 = time.perf_counter()
    run_jobs(preset, work, jobs, executor, address)
    # Wall time of every invocation of this grid (a resumed grid took the sum).
    log = work / "wall_s.json"
    invocations = json.loads(log.read_text()) if log.exists() else []
    invocations.append(time.perf_counter() - t0)
    write_atomically(log, json.dumps(invocations))
    rows, traces = collect_grid(preset, work, band, tariff, tank)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "runs.csv", rows)
    write_atomically(out / "config.json", json.dumps(config, indent=1))
    timings = {"grid_wall_s": sum(invocations), "invocations_wall_s": invocations, "jobs": jobs,
               "executor": executor, "job_cpu_s": grid_cpu(preset, work)}
    write_atomically(out / "versions.json", json.dumps({**versions, **timings}, indent=1))
    from ewh_control.experiment.report import write_report

    write_report(out, rows, traces, {h: builtin_house(h, days=preset.days) for h in preset.all_houses},
                 config, curves=learning_curves(work))
    return timings


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m ewh_control.experiment.grid",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", choices=sorted(PRESETS), default="full")
    p.add_argument("--out", default=None, help="report folder (default docs/experiment for full, "
                                               "runs/experiment-quick-report for quick)")
    p.add_argument("--work", default=None, help="checkpoints and traces (default runs/experiment-PRESET)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="worker processes, or a local Ray instance's CPUs (default: this machine's cores)")
    p.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="where the jobs run: worker processes here, or Ray tasks (docs/scale.md)")
    p.add_argument("--address", default=None,
                   help="the Ray cluster to join (HOST:PORT; default RAY_ADDRESS, else a local instance)")
    args = p.parse_args(argv)
    if args.address and args.executor != "ray":
        p.error("--address joins a Ray cluster: it needs --executor ray")
    out = Path(args.out or ("docs/experiment" if args.preset == "full"
                            else f"runs/experiment-{args.preset}-report"))
    work = Path(args.work or f"runs/experiment-{args.preset}")
    try:
        timings = run_grid(args.preset, out, work, args.jobs, args.executor, args.address)
    except (CheckpointError, ExecutorError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # the executor has stopped every job: what finished is in WORK
        print(f"\ninterrupted: the grid stopped; run it again to resume from {work}", file=sys.stderr)
        return INTERRUPTED
    print(f"grid done in {timings['grid_wall_s']:.0f} s; report in {out / 'report.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
