"""The fleet's households: sampled per house from stated distributions, built with the project's
generators (docs/scale.md, "A fleet study", says why each distribution).

Every house i of a fleet with seed S draws from its own numpy stream SeedSequence((S, i)), so a
house is the same whichever chunk, process or machine builds it. What all houses share is
computed once per process and cached: the local calendar of the year (ewh_sim.load.local_time),
and the PV library, one pvlib series per orientation at 1 kWp on the fleet's weather year (the
TRY weather of one site: neighbours on a feeder see the same sky); a house's PV is its
orientation's series times its kWp (the model is linear in kWp with P_inv = kWp x 1 kW).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ewh_sim.forecast import daily_features
from ewh_sim.household import DEFAULT_START, HouseholdData, draw_l
from ewh_sim.load import expected_kwh, load_w_by_events, local_day_index, local_time
from ewh_sim.tank import TankParams

STEPS_PER_DAY = 96
# (name, tilt [deg], azimuth [deg clockwise from north], share of the PV houses)
ORIENTATIONS = (("south", 35.0, 180.0, 0.50), ("south-east", 35.0, 135.0, 0.15),
                ("south-west", 35.0, 225.0, 0.15), ("east", 35.0, 90.0, 0.10),
                ("west", 35.0, 270.0, 0.10))
PV_SHARE = 0.40              # households with PV
PV_KWP_MEDIAN, PV_KWP_SIGMA, PV_KWP_RANGE = 5.0, 0.35, (1.5, 10.0)
LOAD_KWH_MEDIAN, LOAD_KWH_SIGMA, LOAD_KWH_RANGE = 3500.0, 0.35, (1500.0, 9000.0)
DRAW_L_MEDIAN, DRAW_L_SIGMA, DRAW_L_RANGE = 150.0, 0.40, (50.0, 400.0)
# Tank sizes by hot-water use (an installer's sizing rule): up to 110 L/day 150 L, up to 230 L/day
# 200 L (the project's default tank), above 300 L; (volume [L], height [m]); 2.4 kW element.
TANK_SIZES = ((110.0, 150.0, 1.0), (230.0, 200.0, 1.2), (float("inf"), 300.0, 1.6))
T_INIT_RANGE_C = (45.0, 55.0)  # the comfort band: no two tanks start alike


def tank_catalogue() -> tuple[TankParams, ...]:
    """TankParams of each tank size, in TANK_SIZES order (index = a house's `tank` field)."""
    return tuple(TankParams(volume_l=v, height_m=h) for _, v, h in TANK_SIZES)


@dataclass(frozen=True)
class HouseSpec:
    """What was sampled for one house."""

    index: int
    load_kwh: float      # expected yearly inflexible load
    draw_l_per_day: float  # expected hot-water use at the tap
    tank: int            # index into tank_catalogue()
    orientation: int     # index into ORIENTATIONS, -1 without PV
    kwp: float           # PV size, 0 without PV
    t_init_c: float      # the tank's temperature at the start, both layers


def _lognormal(rng: np.random.Generator, median: float, sigma: float, bounds) -> float:
    return float(np.clip(median * np.exp(sigma * rng.standard_normal()), *bounds))


def house_streams(seed: int, index: int) -> list[np.random.SeedSequence]:
    """The independent streams of house `index`: its parameters, its load, its draws."""
    return np.random.SeedSequence((seed, index)).spawn(3)


def sample_house(seed: int, index: int) -> HouseSpec:
    rng = np.random.default_rng(house_streams(seed, index)[0])
    load_kwh = _lognormal(rng, LOAD_KWH_MEDIAN, LOAD_KWH_SIGMA, LOAD_KWH_RANGE)
    draw = _lognormal(rng, DRAW_L_MEDIAN, DRAW_L_SIGMA, DRAW_L_RANGE)
    has_pv = rng.random() < PV_SHARE
    shares = np.array([o[3] for o in ORIENTATIONS])
    orientation = int(rng.choice(len(ORIENTATIONS), p=shares / shares.sum()))
    kwp = _lognormal(rng, PV_KWP_MEDIAN, PV_KWP_SIGMA, PV_KWP_RANGE)
    t_init = float(rng.uniform(*T_INIT_RANGE_C))
    tank = next(j for j, (limit, _, _) in enumerate(TANK_SIZES) if draw <= limit)
    return HouseSpec(index, load_kwh, draw, tank, orientation if has_pv else -1,
                     round(kwp, 2) if has_pv else 0.0, t_init)


@dataclass(frozen=True)
class Calendar:
    """The year's per-step calendar, shared by every house of a fleet."""

    start_s: float
    n_steps: int
    local: object            # ewh_sim.load.LocalTime
    local_day: np.ndarray    # local calendar day of each step (forecast features, Eq. 8-9)


@lru_cache(maxsize=2)
def calendar(days: int) -> Calendar:
    start_s = DEFAULT_START.timestamp()
    n = days * STEPS_PER_DAY
    return Calendar(start_s, n, local_time(start_s, n), local_day_index(start_s, n))


@lru_cache(maxsize=2)
def pv_library(days: int) -> np.ndarray:
    """PV [W] per orientation at 1 kWp (P_inv 1 kW), shape (len(ORIENTATIONS), steps): pvlib on
    the TRY weather (ewh_sim.pv), one fixed cloud pattern, the same for every fleet."""
    from ewh_sim.pv import pv_power_w

    out = [pv_power_w(DEFAULT_START, days, 1.0, tilt, azimuth, seed=0) for _, tilt, azimuth, _ in ORIENTATIONS]
    return np.stack(out)


def pv_w(spec: HouseSpec, days: int) -> np.ndarray:
    if spec.orientation < 0:
        return np.zeros(days * STEPS_PER_DAY)
    return pv_library(days)[spec.orientation] * spec.kwp


@lru_cache(maxsize=1)
def _year_kwh() -> tuple[float, float]:
    """ewh_sim.load.expected_kwh of the year at size 0 and 1 (size_for_kwh's two terms)."""
    local = calendar(365).local
    return expected_kwh(local, 0.0), expected_kwh(local, 1.0)


def load_size(load_kwh: float) -> float:
    """ewh_sim.load.size_for_kwh on the year, with its two expectations cached (same floats)."""
    base_kwh, unit_kwh = _year_kwh()
    return (load_kwh - base_kwh) / (unit_kwh - base_kwh)


def build_house(seed: int, spec: HouseSpec, days: int) -> HouseholdData:
    """House spec.index's first `days` (the load sized on the whole year), as a HouseholdData."""
    cal = calendar(days)
    _, load_seq, draw_seq = house_streams(seed, spec.index)
    load = load_w_by_events(np.random.default_rng(load_seq), cal.local, load_size(spec.load_kwh))
    draw = draw_l(np.random.default_rng(draw_seq), cal.local, spec.draw_l_per_day)
    return HouseholdData(name=f"fleet-{spec.index}", start_s=cal.start_s, pv_w=pv_w(spec, days),
                         load_w=load, draw_l=draw,
                         inverter_w=spec.kwp * 1000.0 if spec.kwp > 0 else None)


def forecast_features(house: HouseholdData, days: int) -> tuple[np.ndarray, np.ndarray]:
    """(F_E, F_P [W]) per local day, Eq. 8-9, exactly as ewh_sim.forecast.house_forecast_features
    computes them for each day's steps (perfect forecast, P_inv or the series' peak), on the
    shared calendar."""
    inverter_w = house.inverter_w or max(float(np.max(house.pv_w, initial=0.0)), 1.0)
    _, f_e, f_p = daily_features(house.pv_w, calendar(days).local_day, inverter_w, house.step_s)
    return f_e, f_p
