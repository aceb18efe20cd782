"""A chunk of the fleet: build its houses, run every controller's year (fleet_kernel), meter them.

`run_chunk` is the unit of work an executor ships (a Ray task, a process-pool job, or a plain
call): it takes only (seed, first house, house count, days, checkpoint) and returns each house's
metrics and the chunk's feeder series per controller; the houses' traces never leave it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from datetime import datetime
from functools import lru_cache
from zoneinfo import ZoneInfo

import numpy as np

from ewh_control.control.comfort_floor import PEAK_FLOOR_W
from ewh_control.control.decision import Observation
from ewh_control.control.rules import RuleBasedController
from ewh_control.experiment import fleet_houses as fh
from ewh_control.experiment.fleet_kernel import ACTOR, HC, RBC, run_year
from ewh_control.learning.mdp import quarter_of_day
from ewh_control.learning.policy import SHIPPED_POLICY
from ewh_sim.comfort import ComfortBand
from ewh_sim.tank import TankParams, TwoLayerTank, heat_capacity_j_per_k
from tariff_monitor.tariff import TariffParams

BEST_T_RBC_H = 13.0  # docs/experiment/report.md: the best t_RBC on four of the five houses
CONTROLLERS = ("hc", "rbc13", "shipped")  # fleet.json's names
METRICS = ("bill_eur", "mmp_kw", "cold_draws", "peak_kw", "ewh_kwh", "offtake_kwh")


@dataclass(frozen=True)
class ChunkResult:
    """Per controller: each house's METRICS (arrays in house order) and the feeder [mW]."""

    first: int
    houses: dict[str, np.ndarray]           # sampled parameters per house (HouseSpec fields)
    metrics: dict[str, dict[str, np.ndarray]]
    feeder_mw: dict[str, np.ndarray]        # int64 (steps,)
    cpu_s: float                            # process CPU time of the chunk


@lru_cache(maxsize=2)
def step_tables(days: int):
    """Per step: local quarter (Eq. 7's t), local day index, local month index; the RBC window
    (RuleBasedController.act's own answer with u_prev 0); the months' (length_s, intervals)."""
    cal = fh.calendar(days)
    stamps = cal.start_s + 900.0 * np.arange(cal.n_steps)
    rbc = RuleBasedController(t_rbc_h=BEST_T_RBC_H)
    window = np.array([rbc.act(Observation(s, 50.0, 50.0, 0.0, 0.0, 0)) == 1 for s in stamps.tolist()])
    tz = ZoneInfo(rbc.timezone)
    labels = [(d.year, d.month) for d in (datetime.fromtimestamp(s, tz) for s in stamps.tolist())]
    months = list(dict.fromkeys(labels))
    month = np.array([months.index(m) for m in labels], dtype=np.int64) if len(months) > 1 else \
        np.zeros(cal.n_steps, dtype=np.int64)
    lengths = []
    for y, m in months:
        start = datetime(y, m, 1, tzinfo=tz).timestamp()
        end = datetime(y + 1, 1, 1, tzinfo=tz).timestamp() if m == 12 else datetime(y, m + 1, 1, tzinfo=tz).timestamp()
        lengths.append((end - start, int(np.sum(month == months.index((y, m))))))
    day_first = np.flatnonzero(np.r_[True, cal.local_day[1:] != cal.local_day[:-1]])
    day = np.cumsum(np.r_[0, cal.local_day[1:] != cal.local_day[:-1]]).astype(np.int64)
    return quarter_of_day(stamps), day, day_first, month, window, tuple(lengths)


@lru_cache(maxsize=2)
def actor_arrays(checkpoint: str):
    """kernel_actor of a checkpoint read by the agent node's own loader (load_numpy_policy)."""
    from ewh_control.learning.numpy_policy import load_numpy_policy

    return kernel_actor(load_numpy_policy(checkpoint))


def kernel_actor(p):
    """A NumpyPolicy's layers as fleet_kernel.run_year takes them (float32): (w0, b0, w1, b1,
    wq, bq, mix, expert, net_load); an expert or fully connected actor, 5 or 6 inputs."""
    (w0, b0), (w1, b1), (w2, b2) = p.layers
    w0, b0, w1, b1 = w0[0], b0[0, 0], w1[0], b1[0, 0]
    if p.kind == "expert":  # (1, 96, K, in, 1), (1, 96, K, 1, 1) -> (96, K, in), (96, K)
        wq, bq, mix = w2[0, ..., 0], b2[0, :, :, 0, 0], p.mix
    else:  # one output layer (in, 1), (1, 1): every quarter the same, one term of weight 1
        wq = np.repeat(w2[0, :, 0][None, None, :], 96, axis=0)
        bq = np.repeat(b2[0, 0][None, :], 96, axis=0)
        mix = np.ones((96, 1), np.float32)
    if p.floor.adapt_step_c > 0 or p.floor.volume_margin_c >= 0 or p.floor.peak_volume_margin_c >= 0:
        raise ValueError("the fleet kernel does not run the comfort floor's adaptive raise or its draw "
                         "volumes (comfort_floor_adapt_step_c > 0, comfort_floor_volume_margin_c or "
                         "_peak_volume_margin_c >= 0): run such a checkpoint house by house "
                         "(ewh_control.simulation.in_process)")
    arrays = [np.ascontiguousarray(a, dtype=np.float32) for a in (w0, b0, w1, b1, wq, bq, mix)]
    floor = np.array([p.floor.raise_c, p.floor.draw_l, p.floor.guard_kw * 1000.0, p.floor.peak_hours,
                      PEAK_FLOOR_W, p.floor.draw_days, p.floor.day_ago,
                      p.floor.draw_hours, p.floor.preempt_c])
    return (*arrays, p.kind == "expert", p.n_inputs == 6, floor)


def estimate_arrays(catalogue) -> np.ndarray:
    """Per tank size, what the comfort floor's draw estimate takes (fleet_kernel._tap_litres): the
    agent is configured with its tank's volume and element (PPOController volume_l, rated_power_w)
    and assumes the rest (height, losses) as TankParams' defaults, as the agent node does."""
    rows = []
    for tank in catalogue:
        t = TankParams(volume_l=tank.volume_l, rated_power_w=tank.rated_power_w)
        rows.append([heat_capacity_j_per_k(t.volume_l), t.ua_top_w_per_k + t.ua_bottom_w_per_k, t.rated_power_w,
                     t.ambient_c, heat_capacity_j_per_k(1.0) * (t.tap_c - t.inlet_c), t.step_s])
    return np.array(rows)


def bills(offtake_kwh, injection_kwh, month_peak_w, lengths, tariff: TariffParams, step_s: float):
    """(bill [EUR], MMP [kW]) per house, TariffMeter.bill's and mmp_kw's operations on arrays."""
    fraction = sum(intervals * step_s / length_s for length_s, intervals in lengths) / 12.0
    window = month_peak_w[:, -tariff.mmp_window_months:]
    total = 0
    for m in range(window.shape[1]):
        total = total + np.maximum(tariff.peak_floor_kw, window[:, m] / 1000.0)
    mmp = total / window.shape[1]
    bill = (tariff.energy_price_eur_per_kwh * offtake_kwh
            + tariff.capacity_price_eur_per_kw_year * mmp * fraction
            + tariff.energy_tax_eur_per_kwh * offtake_kwh
            + tariff.fixed_tax_eur_per_year * fraction
            - tariff.injection_price_eur_per_kwh * injection_kwh)
    return bill, mmp


@dataclass(frozen=True)
class ChunkInputs:
    """A chunk's series as fleet_kernel.run_year takes them: rows grouped by tank size."""

    days: int
    order: np.ndarray        # house (position in the chunk) of each row
    groups: np.ndarray       # row bounds of each tank size
    load_w: np.ndarray       # (steps, N)
    draw_l: np.ndarray       # (steps, N), clipped to each tank (Plant.admissible_draw_l)
    f_e: np.ndarray          # (days, N), Eq. 8
    f_p_w: np.ndarray        # (days, N), Eq. 9
    orientation: np.ndarray  # (N,) into ORIENTATIONS, -1 without PV
    kwp: np.ndarray          # (N,)
    t_init_c: np.ndarray     # (N,) both layers at the start


def prepare(houses, specs: list[fh.HouseSpec], days: int) -> ChunkInputs:
    """The inputs for run_year of the houses built from `specs` (fleet_houses.build_house):
    `houses` is their list, or a function of a position giving one (built when its row is
    filled, so a chunk never holds its HouseholdData records all at once)."""
    house = houses if callable(houses) else houses.__getitem__
    catalogue = fh.tank_catalogue()
    day_first = step_tables(days)[2]
    tanks = np.array([s.tank for s in specs])
    order = np.argsort(tanks, kind="stable")
    groups = np.searchsorted(tanks[order], np.arange(len(catalogue) + 1)).astype(np.int64)
    n, steps = len(specs), fh.calendar(days).n_steps
    load, draw = np.empty((steps, n)), np.empty((steps, n))
    f_e, f_p = np.empty((day_first.size, n)), np.empty((day_first.size, n))
    orientation, kwp, t_init = np.full(n, -1, np.int64), np.zeros(n), np.zeros(n)
    for row, r in enumerate(order):
        h = house(int(r))
        load[:, row] = h.load_w
        draw[:, row] = np.minimum(h.draw_l, catalogue[tanks[r]].max_draw_l_per_step)
        f_e[:, row], f_p[:, row] = fh.forecast_features(h, days)
        orientation[row], kwp[row], t_init[row] = specs[r].orientation, specs[r].kwp, specs[r].t_init_c
    return ChunkInputs(days, order, groups, load, draw, f_e, f_p, orientation, kwp, t_init)


def simulate(inputs: ChunkInputs, controller: str, checkpoint: str = SHIPPED_POLICY,
             band: ComfortBand = ComfortBand(), tariff: TariffParams = TariffParams()):
    """Run `controller` ("hc", "rbc13", "shipped") on a chunk: (per-house METRICS in the
    houses' order, feeder [mW] int64 per step)."""
    catalogue = fh.tank_catalogue()
    quarter, day, _, month, window, lengths = step_tables(inputs.days)
    n, steps = inputs.load_w.shape[1], inputs.load_w.shape[0]
    coeffs = np.stack([TwoLayerTank(t).coefficients for t in catalogue])
    fraction = np.array([t.top_volume_fraction for t in catalogue])
    kind = {"hc": HC, "rbc13": RBC, "shipped": ACTOR}[controller]
    feeder = np.empty(steps, np.int64)
    out = {name: np.empty(n) for name in ("offtake_kwh", "injection_kwh", "ewh_kwh", "peak_w")}
    month_peak = np.empty((n, len(lengths)))
    cold = np.empty(n, np.int64)
    status = run_year(kind, window, quarter, month, day, inputs.groups, coeffs, fraction, band.t_min_c,
                      band.t_max_c, inputs.t_init_c, fh.pv_library(inputs.days), inputs.orientation, inputs.kwp,
                      inputs.load_w, inputs.draw_l, inputs.f_e, inputs.f_p_w, *actor_arrays(checkpoint),
                      estimate_arrays(catalogue), 900.0 / 3.6e6, feeder, out["offtake_kwh"],
                      out["injection_kwh"], out["ewh_kwh"], month_peak, cold, out["peak_w"])
    if status != 0:
        raise ValueError(f"fleet: the tank refused a step's input (kernel status {status})")
    bill, mmp = bills(out["offtake_kwh"], out["injection_kwh"], month_peak, lengths, tariff, 900.0)
    back = np.empty(n, np.int64)
    back[inputs.order] = np.arange(n)  # row of each house
    metrics = {"bill_eur": bill, "mmp_kw": mmp, "cold_draws": cold.astype(float),
               "peak_kw": out["peak_w"] / 1000.0, "ewh_kwh": out["ewh_kwh"],
               "offtake_kwh": out["offtake_kwh"]}
    return {k: v[back] for k, v in metrics.items()}, feeder


def run_chunk(seed: int, first: int, count: int, days: int, checkpoint: str = SHIPPED_POLICY,
              controllers: tuple[str, ...] = CONTROLLERS) -> ChunkResult:
    """Houses first .. first + count - 1 of the fleet of `seed`: every controller's year."""
    cpu0 = time.process_time()
    specs = [fh.sample_house(seed, i) for i in range(first, first + count)]
    inputs = prepare(lambda r: fh.build_house(seed, specs[r], days), specs, days)
    metrics, feeder = {}, {}
    for name in controllers:
        metrics[name], feeder[name] = simulate(inputs, name, checkpoint)
    fields = {f: np.array([getattr(s, f) for s in specs]) for f in HOUSE_FIELDS}
    return ChunkResult(first, fields, metrics, feeder, time.process_time() - cpu0)


HOUSE_FIELDS = ("index", "load_kwh", "draw_l_per_day", "tank", "orientation", "kwp", "t_init_c")
