"""The perfect-foresight optimum of a house-year: the bill-optimal heater schedule and a proven bound.

Given the whole window's PV, load and draws (any dataset or imported file):

1. Bound (ewh_control.planning.house_bound): the window programme over the whole run
   (ewh_control.planning.problem, comfort T_b >= T_min without margin), each month's peak floor
   raised to its proven least peak; the larger of its LP relaxation and its Lagrangian bound: a
   proven lower bound of the model's bill (Eq. 3, month peaks of Eq. 1, injection unpaid), fixed
   tax added.
2. Schedule: closed-loop relax-and-fix. Every `commit_steps` (4 h) a MILP (HiGHS) plans from the
   two-layer plant's real state, binary for the committed steps and the
   `integer_lookahead_steps` (4 h) after them, relaxed to [0, 1] for the rest of the
   `lookahead_steps` (24 h), with the month's realised peak so far (at least its least peak) as
   its free peak level and the year LP's mean temperature at the lookahead's end as terminal heat; the
   committed steps then run through the plant with the backup H (Eq. 10) on top. Re-planning
   from the plant's state keeps model error from accumulating. Run at the margin_c (0.2 K) comfort
   margin and once more at none (`second_margin_c`); the cheaper realised schedule with no more
   cold draws is kept (`passes`).
3. Polish (ewh_control.planning.polish): each 2-day block of the bound's partition planned
   again as one MILP from the plant's state at its start; the polished schedule is kept when it
   realises cheaper with no more cold draws (`passes["polish"]`).
4. Realised optimum: that schedule played by a controller through the vectorised env
   (EWHVecEnv.run_controllers) and metered as the experiment meters every baseline.

Gap = (realised - bound) / realised: it holds the model's error, the decomposition and the
integer rounding at once. Time limits: `block_time_limit_s` per MILP and `time_limit_s` for all
of a house's MILPs; on either, HiGHS's best schedule is used (or the rounded LP when it has
none) and counted in `block_status`; the bound is unaffected (LPs are always solved to the end).

Cost: 5-10 min of one core per house-year (most of it the bound's 2-day MILPs, then two passes
of 2,190 block MILPs and the year LP); houses are independent, so `solve_many` runs them in
worker processes (both cores) and keeps each result in a cache keyed by a hash of everything it
depends on (the data, the tank, comfort band, tariff, initial temperature, the solver settings
and this package's source), so a rerun solves nothing.
`python -m ewh_control.planning.optimum --house house1 --out DIR`.
"""

from __future__ import annotations

import argparse
import hashlib
import inspect
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from ewh_control.planning.house_bound import (
    BOUND_BLOCK_STEPS,
    BOUND_REFINE_BLOCKS,
    BOUND_REFINE_TIME_LIMIT_S,
    BOUND_TIME_LIMIT_S,
    bound_blocks,
    fixed_tax_eur,
    proven_bound,
    year_window,
)
from ewh_control.planning.model import TankModel
from ewh_control.planning.polish import play, polish
from ewh_control.planning.problem import Window, plan
from ewh_sim.comfort import ComfortBand
from ewh_sim.household import HouseholdData
from ewh_sim.tank import TankParams, TwoLayerTank
from tariff_monitor.tariff import TariffParams

MIN_STEPS = 4  # a window must hold at least one hour


@dataclass(frozen=True)
class ScheduleController:
    """Plays a fixed schedule u by step stamp (the optimum's realisation); H stays on top."""

    start_s: float
    step_s: float
    u: tuple

    def act(self, obs) -> int:
        k = int(round((obs.stamp_s - self.start_s) / self.step_s))
        if not 0 <= k < len(self.u):
            raise ValueError(f"stamp {obs.stamp_s} is outside the schedule ({len(self.u)} steps "
                             f"from {self.start_s})")
        return int(self.u[k])


@dataclass
class OptimumResult:
    house: str
    u: np.ndarray                    # the schedule (policy proposals), int8 per step
    bound_eur: float                 # proven lower bound of the bill (LP, or Lagrangian: bound_detail)
    realised: dict                   # simulation.summarize of the schedule through the plant
    solve_s: float
    block_status: dict = field(default_factory=dict)  # status -> number of block MILPs
    calibration: dict = field(default_factory=dict)
    hit_time_limit: bool = False
    cpu_s: float = 0.0               # process CPU time of the solve (solve_s is wall time)
    trace: dict = field(default_factory=dict)  # TRACE_FIELDS of the realisation (EWHVecEnv)
    bound_detail: dict = field(default_factory=dict)  # the LP and Lagrangian bounds, day MILPs
    passes: dict = field(default_factory=dict)  # each margin's realised bill, MMP, cold draws; which is kept

    @property
    def realised_eur(self) -> float:
        return self.realised["bill_eur"]["total_eur"]

    @property
    def gap(self) -> float:
        return (self.realised_eur - self.bound_eur) / self.realised_eur

    def row(self) -> dict:
        return {"house": self.house, "realised_bill_eur": self.realised_eur,
                "realised_mmp_kw": self.realised["mmp_kw"], "bound_eur": self.bound_eur,
                "gap": self.gap, "solve_s": self.solve_s, "cpu_s": self.cpu_s,
                "hit_time_limit": self.hit_time_limit,
                "block_status": self.block_status, "comfort_violations": self.realised["comfort_violations"],
                "monthly_peaks_kw": self.realised["monthly_peaks_kw"], "calibration": self.calibration,
                "bound_detail": self.bound_detail, "passes": self.passes}


def solve_house(house: HouseholdData, tank: TankParams = TankParams(), band: ComfortBand = ComfortBand(),
                tariff: TariffParams = TariffParams(), t_init_c: float = 50.0, margin_c: float = 0.2,
                time_limit_s: float = 3600.0, block_time_limit_s: float = 5.0, mip_rel_gap: float = 1e-3,
                commit_steps: int = 16, lookahead_steps: int = 96, integer_lookahead_steps: int = 16,
                bound_block_steps: int = BOUND_BLOCK_STEPS, bound_time_limit_s: float = BOUND_TIME_LIMIT_S,
                bound_refine_blocks: int = BOUND_REFINE_BLOCKS,
                bound_refine_time_limit_s: float = BOUND_REFINE_TIME_LIMIT_S,
                second_margin_c: float | None = 0.0, block_bound: bool = True,
                polish_time_limit_s: float | None = 5.0, progress=None) -> OptimumResult:
    """The realised optimum and the proven bound of one house's run (<= 12 months). These
    defaults are the experiment's (`SOLVER_DEFAULTS` reads them from here). block_bound False
    proves the year LP's bound alone, without the Lagrangian bound's block MILPs (about 90 % of a
    house-year's CPU): for a row that needs the schedule only (the grid's held-out houses).
    polish_time_limit_s None skips the polish (step 3 of the module's docstring)."""
    if (not time_limit_s > 0 or not block_time_limit_s > 0 or not bound_time_limit_s > 0
            or not bound_refine_time_limit_s > 0 or not (polish_time_limit_s is None or polish_time_limit_s > 0)):
        raise ValueError(f"solver time limits must be > 0 s, got time_limit_s={time_limit_s!r}, "
                         f"block_time_limit_s={block_time_limit_s!r}, bound_time_limit_s={bound_time_limit_s!r}, "
                         f"bound_refine_time_limit_s={bound_refine_time_limit_s!r}, "
                         f"polish_time_limit_s={polish_time_limit_s!r}")
    if bound_refine_blocks < 0:
        raise ValueError(f"bound_refine_blocks must be >= 0, got {bound_refine_blocks!r}")
    if commit_steps < 1 or lookahead_steps < 0 or not 0 <= integer_lookahead_steps <= lookahead_steps:
        raise ValueError(f"commit_steps must be >= 1, lookahead_steps >= 0 and integer_lookahead_steps "
                         f"within [0, lookahead_steps], got {commit_steps}, {lookahead_steps}, "
                         f"{integer_lookahead_steps}")
    n = len(house)
    if n < MIN_STEPS:
        raise ValueError(f"house {house.name!r}: the window has {n} steps, the optimum needs at least "
                         f"{MIN_STEPS} ({MIN_STEPS * house.step_s / 3600:g} h)")
    if house.step_s != tank.step_s:
        raise ValueError(f"house step_s {house.step_s} s differs from the tank's {tank.step_s} s")
    started, started_cpu = time.perf_counter(), time.process_time()
    model = TankModel.from_params(tank)
    stamps = house.start_s + house.step_s * np.arange(n)
    year = year_window(house, model, band, tariff, t_init_c, bound_block_steps, bound_time_limit_s)
    e_draw = year.e_draw_j   # year_window refuses draws the tank cannot deliver
    lp = plan(model, year, t_init_c, 0.0, band, tariff, margin_c=0.0, integer=False)
    if block_bound:
        bound, bound_detail = proven_bound(house, tank, band, tariff, t_init_c, bound_block_steps,
                                           bound_time_limit_s, lp_eur=lp.bound_eur, year=year,
                                           refine_blocks=bound_refine_blocks,
                                           refine_time_limit_s=bound_refine_time_limit_s)
    else:
        bound = lp.bound_eur + fixed_tax_eur(stamps, tariff, house.step_s)
        bound_detail = {"lp_eur": bound}
    bound_detail["min_peaks_kw"] = [round(float(p), 6) for p in year.peak_floor_kw]

    month = year.month
    starts = list(range(0, n, commit_steps)) + [n]

    def relax_and_fix(margin: float) -> tuple[np.ndarray, dict, bool]:
        plant = TwoLayerTank(tank, n=1, t_init_c=t_init_c)
        u_sched = np.zeros(n, dtype=np.int8)
        peak_so_far = np.array(year.peak_floor_kw, dtype=float)   # each month's proven least peak
        statuses: dict[str, int] = {}
        hit = False
        blocks = range(len(starts) - 1)
        for d in (progress(blocks, desc=house.name, unit="block") if progress else blocks):
            lo, hi = starts[d], starts[d + 1]
            t_m, s0 = model.state_from_readings(float(plant.t_backup_c[0]), float(plant.t_mean_c[0]))
            t_b = float(plant.t_backup_c[0])
            forced = 1 if t_b <= band.t_min_c else (0 if t_b >= band.t_max_c else None)
            end = min(hi + lookahead_steps, n)
            months_here = np.unique(month[lo:end])
            floor = peak_so_far[months_here]
            window = Window(pv_w=house.pv_w[lo:end], load_w=house.load_w[lo:end], e_draw_j=e_draw[lo:end],
                            month=np.searchsorted(months_here, month[lo:end]),
                            peak_weight_eur_per_kw=year.peak_weight_eur_per_kw[months_here],
                            peak_floor_kw=floor)
            left = time_limit_s - (time.perf_counter() - started)
            limit = max(min(block_time_limit_s, left / (len(starts) - 1 - d)), 1e-3)
            t_end = None if end == n else min(float(lp.t_c[end]), band.t_max_c)
            kwargs = dict(margin_c=margin, time_limit_s=limit, mip_rel_gap=mip_rel_gap, u_first=forced,
                          integer_steps=hi - lo + integer_lookahead_steps)
            try:
                block = plan(model, window, t_m, s0, band, tariff, t_end_min_c=t_end, **kwargs)
            except ValueError:  # the terminal heat is out of reach from this state: plan without it
                block = plan(model, window, t_m, s0, band, tariff, **kwargs)
            except RuntimeError:  # HiGHS failed on this block's LP both ways: heat as H would
                block = None
            status = "no plan (H)" if block is None else block.status
            statuses[status] = statuses.get(status, 0) + 1
            hit |= status != "optimal"
            u_sched[lo:hi] = 0 if block is None else block.u[: hi - lo]
            np.maximum.at(peak_so_far, month[lo:hi], play(plant, house, tank, band, u_sched[lo:hi], lo)[0])
        return u_sched, statuses, hit

    # Relax-and-fix at margin_c, then (second_margin_c) once more at another margin: the model's
    # T_b is the cautious one, so a smaller margin rarely lets H act; the cheaper realised schedule
    # with no more cold draws is kept (`passes`).
    passes = {}
    kept = None
    for margin in [margin_c] + ([second_margin_c] if second_margin_c not in (None, margin_c) else []):
        u_try, status_try, hit_try = relax_and_fix(margin)
        real_try, trace_try = realise(house, u_try, tank, band, tariff, t_init_c)
        passes[f"margin_{margin:g}"] = {"bill_eur": real_try["bill_eur"]["total_eur"], "mmp_kw": real_try["mmp_kw"],
                                        "comfort_violations": real_try["comfort_violations"]}
        if kept is None or _better(real_try, kept[0]):
            kept = (real_try, trace_try, u_try, status_try, hit_try, f"margin_{margin:g}", margin)
    realised, trace, u_sched, statuses, hit, passes["kept"], kept_margin = kept
    if polish_time_limit_s is not None:
        # 4. Polish (ewh_control.planning.polish): each 2-day block of the bound's partition planned
        # again as one MILP from the plant's state; kept when the whole run, realised, is cheaper
        # with no more cold draws (house1's year: 832.11 -> 829.72 EUR, house3's: 929.16 -> 924.88).
        u_pol, detail = polish(house, u_sched, model, year,
                               bound_blocks(house.start_s, n, house.step_s, tariff.timezone, bound_block_steps),
                               tank, band, tariff, t_init_c, kept_margin, polish_time_limit_s, progress=progress)
        real_pol, trace_pol = realise(house, u_pol, tank, band, tariff, t_init_c)
        used = _better(real_pol, realised)
        passes["polish"] = {"bill_eur": real_pol["bill_eur"]["total_eur"], "mmp_kw": real_pol["mmp_kw"],
                            "comfort_violations": real_pol["comfort_violations"], **detail, "used": used}
        if used:
            realised, trace, u_sched = real_pol, trace_pol, u_pol
    return OptimumResult(house=house.name, u=u_sched, bound_eur=bound, realised=realised,
                         solve_s=time.perf_counter() - started, block_status=statuses,
                         calibration=calibration(model, house, trace["u"], tank, t_init_c),
                         hit_time_limit=hit, cpu_s=time.process_time() - started_cpu, trace=trace,
                         bound_detail=bound_detail, passes=passes)


def _better(new: dict, now: dict) -> bool:
    """Whether realised run `new` (a `score` summary) replaces `now`: cheaper with no more cold draws."""
    return (new["bill_eur"]["total_eur"] < now["bill_eur"]["total_eur"]
            and new["comfort_violations"] <= now["comfort_violations"])


def realise(house: HouseholdData, u, tank: TankParams = TankParams(), band: ComfortBand = ComfortBand(),
            tariff: TariffParams = TariffParams(), t_init_c: float = 50.0) -> tuple[dict, dict]:
    """Score schedule u as the experiment scores a baseline: a controller playing it in EWHVecEnv
    (two-layer plant, backup H), then the TariffMeter summary; (summary, per-step trace)."""
    from ewh_control.learning.env import EWHVecEnv, run_controllers

    env = EWHVecEnv([house], tank=tank, band=band, t_init_c=t_init_c)
    trace = run_controllers(env, [ScheduleController(house.start_s, house.step_s, tuple(int(x) for x in u))],
                            env.n_steps)
    row = {name: values[0] for name, values in trace.items()}
    return score(house, row, band, tariff, tank), row


def score(house: HouseholdData, trace: dict, band: ComfortBand, tariff: TariffParams, tank: TankParams) -> dict:
    """simulation.summarize of one env run (TRACE_FIELDS arrays), as the experiment scores runs."""
    from ewh_control.scoring.summary import summarize_arrays

    return summarize_arrays(house, trace, band, tariff, tank)


def calibration(model: TankModel, house: HouseholdData, u_applied, tank: TankParams = TankParams(),
                t_init_c: float = 50.0, horizon_steps: int = 96) -> dict:
    """The model against the two-layer plant on a run's applied commands: RMS and max error [K] of
    the backup temperature T_b and the mean T predicted one step ahead and `horizon_steps` ahead
    (open loop from the plant's state at each day start)."""
    n = len(house)
    plant = TwoLayerTank(tank, n=1, t_init_c=t_init_c)
    draw = np.minimum(house.draw_l, tank.max_draw_l_per_step)
    t_b, t_m, p = np.empty(n + 1), np.empty(n + 1), np.empty(n)
    for k in range(n):
        t_b[k], t_m[k] = plant.t_backup_c[0], plant.t_mean_c[0]
        p[k] = plant.step(int(u_applied[k]), draw[k]).p_el_w[0]
    t_b[n], t_m[n] = plant.t_backup_c[0], plant.t_mean_c[0]
    e = model.draw_energy_j(draw)
    s = np.maximum(0.0, (t_m - t_b) / model.f_top)
    t_next = model.ambient_c + model.a * (t_m[:-1] - model.ambient_c) + model.gain_k_per_w * (p - e / model.step_s)
    s_next = model.strat_next(s[:-1], e, p)
    one_b = model.backup_c(t_next, s_next) - t_b[1:]
    one_m = t_next - t_m[1:]
    ahead_b, ahead_m = [], []
    for start in range(0, n, horizon_steps):
        stop = min(start + horizon_steps, n)
        t, st = model.simulate(t_m[start], s[start], p[start:stop] / model.p_w, e[start:stop])
        ahead_b.append(model.backup_c(t, st)[1:] - t_b[start + 1:stop + 1])
        ahead_m.append(t[1:] - t_m[start + 1:stop + 1])
    ahead_b, ahead_m = np.concatenate(ahead_b), np.concatenate(ahead_m)

    def rms(x):
        return float(np.sqrt(np.mean(np.square(x))))

    return {"one_step_t_backup_rms_k": rms(one_b), "one_step_t_mean_rms_k": rms(one_m),
            "day_ahead_t_backup_rms_k": rms(ahead_b), "day_ahead_t_backup_max_abs_k": float(np.max(np.abs(ahead_b))),
            "day_ahead_t_mean_rms_k": rms(ahead_m)}


def write_outputs(out: Path, result: OptimumResult, house: HouseholdData) -> None:
    """DIR/<house>/schedule.csv (stamp_s,u) and DIR/<house>/summary.json, each written atomically."""
    from ewh_control.atomic import write_atomically, write_json_atomically

    stamps = house.start_s + house.step_s * np.arange(len(house))
    lines = ["stamp_s,u"] + [f"{s:.0f},{int(u)}" for s, u in zip(stamps, result.u)]
    write_atomically(out / house.name / "schedule.csv", "\n".join(lines) + "\n")
    write_json_atomically(out / house.name / "summary.json", result.row())


# The solver settings (all of solve_house's keyword defaults): the experiment's, and the cache key's.
SOLVER_DEFAULTS = {name: p.default for name, p in inspect.signature(solve_house).parameters.items()
                   if p.default is not inspect.Parameter.empty and name != "progress"
                   and not isinstance(p.default, (TankParams, ComfortBand, TariffParams))}


# The modules the optimum runs (the MPC's own, mpc.py and forecasts.py, do not change it).
OPTIMUM_SOURCES = ("bound.py", "highs.py", "house_bound.py", "model.py", "optimum.py", "polish.py", "problem.py")


def cache_key(house: HouseholdData, tank: TankParams, band: ComfortBand, tariff: TariffParams,
              settings: dict, sources: tuple[str, ...] | None = None) -> str:
    """Hash of everything a house's result depends on: its data, the plant, comfort and tariff
    parameters, the solver settings and the source of this package's `sources` (default all:
    a code change re-solves)."""
    digest = hashlib.sha256()
    here = Path(__file__).parent
    source = sorted(here.glob("*.py")) if sources is None else [here / name for name in sorted(sources)]
    meta = {"house": house.name, "start_s": house.start_s, "step_s": house.step_s, "tank": asdict(tank),
            "band": asdict(band), "tariff": asdict(tariff), "settings": settings,
            "source": [hashlib.sha256(f.read_bytes()).hexdigest() for f in source]}
    digest.update(json.dumps(meta, sort_keys=True).encode())
    for values in (house.pv_w, house.load_w, house.draw_l):
        digest.update(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return digest.hexdigest()[:20]


def _cache_paths(cache: Path, house: HouseholdData, key: str) -> tuple[Path, Path]:
    stem = f"{Path(house.name).name}-{key}"
    return cache / f"{stem}.json", cache / f"{stem}.npz"


def _load_cached(cache: Path, house: HouseholdData, key: str) -> OptimumResult | None:
    meta_path, arrays_path = _cache_paths(cache, house, key)
    if not (meta_path.exists() and arrays_path.exists()):
        return None
    meta = json.loads(meta_path.read_text())
    with np.load(arrays_path) as z:
        trace = {name[len("trace."):]: z[name] for name in z.files if name.startswith("trace.")}
        u = z["u"]
    return OptimumResult(house=house.name, u=u, bound_eur=meta["bound_eur"], realised=meta["realised"],
                         solve_s=meta["solve_s"], block_status=meta["block_status"],
                         calibration=meta["calibration"], hit_time_limit=meta["hit_time_limit"],
                         cpu_s=meta["cpu_s"], trace=trace, bound_detail=meta.get("bound_detail", {}),
                         passes=meta.get("passes", {}))


def solve_cached(house: HouseholdData, cache: Path | None, tank: TankParams = TankParams(),
                 band: ComfortBand = ComfortBand(), tariff: TariffParams = TariffParams(), progress=None,
                 **settings) -> OptimumResult:
    """solve_house, or its earlier result from `cache` (None: always solve) if the key matches."""
    settings = {**SOLVER_DEFAULTS, **settings}
    key = cache_key(house, tank, band, tariff, settings, OPTIMUM_SOURCES)
    if cache is not None and (hit := _load_cached(Path(cache), house, key)) is not None:
        return hit
    result = solve_house(house, tank, band, tariff, progress=progress, **settings)
    if cache is not None:
        import io

        from ewh_control.atomic import write_atomically, write_json_atomically

        meta_path, arrays_path = _cache_paths(Path(cache), house, key)
        buf = io.BytesIO()
        np.savez(buf, u=result.u, **{f"trace.{k}": v for k, v in result.trace.items()})
        write_atomically(arrays_path, buf.getvalue())
        meta = {**result.row(), "realised": result.realised, "key": key, "settings": settings}
        write_json_atomically(meta_path, json.loads(json.dumps(meta, default=float)))
        return _load_cached(Path(cache), house, key)  # the same numbers as any later rerun
    return result


def solve_many(houses: list[HouseholdData], cache: Path | None, jobs: int = 2, on_done=None,
               **kwargs) -> list[OptimumResult]:
    """solve_cached for every house, `jobs` worker processes at once (houses are independent);
    on_done(result) as each finishes. Results in the order of `houses`."""
    if jobs <= 1 or len(houses) <= 1:
        out = []
        for house in houses:
            out.append(solve_cached(house, cache, **kwargs))
            if on_done:
                on_done(out[-1])
        return out
    with ProcessPoolExecutor(max_workers=min(jobs, len(houses)), mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(solve_cached, house, cache, **kwargs) for house in houses]
        results = []
        for future in futures:
            results.append(future.result())
            if on_done:
                on_done(results[-1])
    return results


def _float_or_none(text: str) -> float | None:
    if text.strip().lower() == "none":
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'none', got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m ewh_control.planning.optimum",
        description="Perfect-foresight optimum per house: realised bill (schedule through the plant, "
                    "backup H and tariff meter), proven lower bound and gap.")
    parser.add_argument("--house", nargs="+", required=True, help="built-in house names or data files")
    parser.add_argument("--days", type=int, default=365, help="days from the data's start (<= 12 months)")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    d = SOLVER_DEFAULTS
    parser.add_argument("--time-limit", type=float, default=d["time_limit_s"], help="solver seconds per house")
    parser.add_argument("--block-time-limit", type=float, default=d["block_time_limit_s"],
                        help="solver seconds per block MILP")
    parser.add_argument("--mip-gap", type=float, default=d["mip_rel_gap"], help="relative MILP gap HiGHS stops at")
    parser.add_argument("--bound-time-limit", type=float, default=d["bound_time_limit_s"],
                        help="solver seconds per 2-day MILP of the Lagrangian bound (its proven dual bound counts)")
    parser.add_argument("--bound-refine-blocks", type=int, default=d["bound_refine_blocks"],
                        help="bound MILPs stopped at their limit solved again, largest open gap first")
    parser.add_argument("--bound-refine-time-limit", type=float, default=d["bound_refine_time_limit_s"],
                        help="solver seconds of each of those second solves")
    parser.add_argument("--margin", type=float, default=d["margin_c"], help="K kept above T_min on the backup sensor")
    parser.add_argument("--second-margin", type=_float_or_none, default=d["second_margin_c"],
                        help="K of the second relax-and-fix pass (the cheaper with no more cold draws is kept); "
                             "'none': one pass only")
    parser.add_argument("--polish-time-limit", type=_float_or_none, default=d["polish_time_limit_s"],
                        help="solver seconds per 2-day MILP of the polish; 'none': no polish")
    parser.add_argument("--jobs", type=int, default=2, help="houses solved at once (worker processes)")
    parser.add_argument("--cache", type=Path, help="cache of solved houses (default OUT/cache); "
                                                    "a house whose inputs did not change is not solved again")
    args = parser.parse_args(argv)
    from tqdm import tqdm

    from ewh_control.atomic import write_json_atomically
    from ewh_sim.importer import load_house

    rows = []
    try:
        houses = {h.name: h for h in (load_house(name, days=args.days) for name in args.house)}
        settings = dict(margin_c=args.margin, time_limit_s=args.time_limit,
                        block_time_limit_s=args.block_time_limit, mip_rel_gap=args.mip_gap,
                        bound_time_limit_s=args.bound_time_limit, bound_refine_blocks=args.bound_refine_blocks,
                        bound_refine_time_limit_s=args.bound_refine_time_limit, second_margin_c=args.second_margin,
                        polish_time_limit_s=args.polish_time_limit)

        def done(result: OptimumResult) -> None:
            write_outputs(args.out, result, houses[result.house])
            rows.append(result.row())
            note = " (time limit hit: best schedules, gap proven)" if result.hit_time_limit else ""
            tqdm.write(f"{result.house}: realised {result.realised_eur:.2f} EUR, MMP "
                       f"{result.realised['mmp_kw']:.3f} kW, bound {result.bound_eur:.2f} EUR, gap "
                       f"{100 * result.gap:.2f} %, solver {result.solve_s:.0f} s wall, "
                       f"{result.cpu_s:.0f} s CPU{note}")

        solve_many(list(houses.values()), args.cache or args.out / "cache", jobs=args.jobs, on_done=done,
                   progress=tqdm if args.jobs <= 1 else None, **settings)
    except (ValueError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    write_json_atomically(args.out / "summary.json", {"houses": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
