"""Uncontrollable household inputs (PV, inflexible load, hot-water draws) per 15-min step.

``HouseholdData`` is the record every consumer (simulation, playback node) reads, and
``builtin_house`` the registry of named houses. The ``default`` house is generated on the fly,
one fixed year per seed (shorter runs take its first days):
a synthetic stand-in for the paper's training data (Peirelinck et al., Table 1: ~3,780 kWh
load, ~3,770 kWh PV, ~189 l/day hot water) with a simple clear-sky-times-cloud PV model and its
own draw model, seeded and vectorised so a simulated year is cheap and repeatable. The load
model it uses (``ewh_sim.load``) is the project's load model. ``training`` and ``house1`` ..
``house5`` are shipped datasets matching Table 1 (``ewh_sim.datasets``; pvlib PV on DWD TRY
weather, DHWcalc-style draws). Time-of-day behaviour follows local (Europe/Brussels) clock
time, while the series itself advances in uniform UTC steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime
from functools import lru_cache

import numpy as np

from ewh_sim.load import LOCAL_TZ, STEP_S, LocalTime, event_counts, event_steps, load_w, local_time

LATITUDE_DEG = 51.0
LONGITUDE_DEG = 4.4

_STEPS_PER_DAY = 86400 // STEP_S
_J_PER_KWH = 3.6e6


@dataclass(frozen=True)
class HouseholdData:
    """One household's uncontrollable inputs per 15-min step: mean PV power, mean inflexible load, hot-water draw."""

    name: str
    start_s: float
    pv_w: np.ndarray
    load_w: np.ndarray
    draw_l: np.ndarray
    step_s: float = STEP_S
    inverter_w: float | None = None  # PV inverter limit P_inv (W), for the Eq. 8 forecast feature

    def __post_init__(self) -> None:
        if self.inverter_w is not None and not (math.isfinite(self.inverter_w) and self.inverter_w > 0):
            raise ValueError(f"inverter_w must be positive, got {self.inverter_w}")
        if not math.isfinite(self.start_s):
            raise ValueError(f"start_s must be finite, got {self.start_s}")
        if not (math.isfinite(self.step_s) and self.step_s > 0):
            raise ValueError(f"step_s must be positive, got {self.step_s}")
        n_steps = None
        for field in ("pv_w", "load_w", "draw_l"):
            # Copy so later changes to the caller's array cannot alter this record.
            arr = np.array(getattr(self, field), dtype=np.float64)
            if arr.ndim != 1:
                raise ValueError(f"{field} must be 1-D, got shape {arr.shape}")
            if arr.size == 0:
                raise ValueError(f"{field} is empty")
            if n_steps is None:
                n_steps = arr.size
            elif arr.size != n_steps:
                raise ValueError(f"{field} has {arr.size} steps, pv_w has {n_steps}")
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                raise ValueError(f"{field} is not finite at index {bad[0]}: {arr[bad[0]]}")
            bad = np.flatnonzero(arr < 0)
            if bad.size:
                raise ValueError(f"{field} is negative at index {bad[0]}: {arr[bad[0]]}")
            arr.setflags(write=False)
            object.__setattr__(self, field, arr)

    def __len__(self) -> int:
        return self.pv_w.size

    def stamp_s(self, k: int) -> float:
        """Start of step k in UTC epoch seconds; k == len(self) gives the end of the series."""
        if not 0 <= k <= len(self):
            raise ValueError(f"step {k} outside 0..{len(self)}")
        return self.start_s + k * self.step_s

    def window(self, first_step: int, n_steps: int) -> HouseholdData:
        """Steps first_step .. first_step + n_steps - 1 as a new record with its own start."""
        if n_steps < 1 or first_step < 0 or first_step + n_steps > len(self):
            raise ValueError(
                f"window of {n_steps} steps from {first_step} outside 0..{len(self)}"
            )
        part = slice(first_step, first_step + n_steps)
        return HouseholdData(
            name=self.name,
            start_s=self.stamp_s(first_step),
            pv_w=self.pv_w[part],
            load_w=self.load_w[part],
            draw_l=self.draw_l[part],
            step_s=self.step_s,
            inverter_w=self.inverter_w,
        )

    def summary(self) -> dict:
        """Totals comparable with Table 1 of the paper."""
        days = len(self) * self.step_s / 86400
        return {
            "days": days,
            "pv_kwh": float(self.pv_w.sum() * self.step_s / _J_PER_KWH),
            "load_kwh": float(self.load_w.sum() * self.step_s / _J_PER_KWH),
            "draw_l_per_day": float(self.draw_l.sum() / days),
            "load_peak_kw": float(self.load_w.max() / 1000),
        }


def _ar1(rng: np.random.Generator, n: int, phi: float) -> np.ndarray:
    """Unit-variance stationary AR(1) series; a plain loop is fast enough for a year of steps."""
    shocks = (rng.standard_normal(n) * math.sqrt(1 - phi * phi)).tolist()
    out = [0.0] * n
    x = rng.standard_normal()
    for k, e in enumerate(shocks):
        x = phi * x + e
        out[k] = x
    return np.array(out)


# --- PV -------------------------------------------------------------------------------

PV_PEAK_W = 4000.0
PV_TILT_DEG = 35.0  # facing due south
PV_PERFORMANCE_RATIO = 0.85  # inverter, wiring, temperature and soiling losses
_SOLAR_CONSTANT_W_M2 = 1361.0
_GROUND_ALBEDO = 0.2
# Cloud process: a daily weather level plus faster intra-day variation, mapped to a
# cloud fraction and then to the Kasten-Czeplak clear-sky index 1 - 0.75 c^3.4.
_CLOUD_MEAN = 2.55  # logit of typical cloud fraction; sets the annual yield
_CLOUD_WINTER_EXTRA = 1.0  # winters in Flanders are cloudier than summers
_CLOUD_DAILY_SD, _CLOUD_DAILY_PHI = 1.0, 0.3
_CLOUD_STEP_SD, _CLOUD_STEP_PHI = 1.5, 0.8


def _clear_sky_poa_w_m2(mid_s: np.ndarray) -> np.ndarray:
    """Clear-sky irradiance on the module: NOAA sun position, Meinel beam, isotropic diffuse."""
    days = mid_s / 86400
    utc_day = np.floor(days)
    utc_hour = (days - utc_day) * 24
    dates = utc_day.astype(np.int64).astype("datetime64[D]")
    doy = (dates - dates.astype("datetime64[Y]")).astype(np.float64)
    gamma = 2 * np.pi / 365 * (doy + (utc_hour - 12) / 24)
    decl = (
        0.006918 - 0.399912 * np.cos(gamma) + 0.070257 * np.sin(gamma)
        - 0.006758 * np.cos(2 * gamma) + 0.000907 * np.sin(2 * gamma)
        - 0.002697 * np.cos(3 * gamma) + 0.00148 * np.sin(3 * gamma)
    )
    eq_time_min = 229.18 * (
        0.000075 + 0.001868 * np.cos(gamma) - 0.032077 * np.sin(gamma)
        - 0.014615 * np.cos(2 * gamma) - 0.040849 * np.sin(2 * gamma)
    )
    solar_time_min = utc_hour * 60 + eq_time_min + 4 * LONGITUDE_DEG
    hour_angle = np.radians(solar_time_min / 4 - 180)
    lat = math.radians(LATITUDE_DEG)
    tilt = math.radians(PV_TILT_DEG)
    cos_zenith = np.sin(lat) * np.sin(decl) + np.cos(lat) * np.cos(decl) * np.cos(hour_angle)
    # A south-facing plane tilted by beta sees the sun as a horizontal plane at latitude - beta.
    cos_incidence = (
        np.sin(lat - tilt) * np.sin(decl) + np.cos(lat - tilt) * np.cos(decl) * np.cos(hour_angle)
    )
    up = cos_zenith > 0
    mu = np.where(up, cos_zenith, 1.0)
    zenith_deg = np.degrees(np.arccos(np.clip(mu, -1, 1)))
    air_mass = 1 / (mu + 0.50572 * (96.07995 - zenith_deg) ** -1.6364)  # Kasten-Young
    beam = _SOLAR_CONSTANT_W_M2 * 0.7 ** (air_mass**0.678)
    diffuse = 0.1 * beam
    horizontal = beam * mu + diffuse
    poa = (
        beam * np.maximum(cos_incidence, 0)
        + diffuse * (1 + math.cos(tilt)) / 2
        + horizontal * _GROUND_ALBEDO * (1 - math.cos(tilt)) / 2
    )
    return np.where(up, poa, 0.0)


def _pv_w(rng: np.random.Generator, start_s: float, local: LocalTime) -> np.ndarray:
    n_steps = local.hour.size
    mid_s = start_s + STEP_S * (np.arange(n_steps) + 0.5)
    n_days = -(-n_steps // _STEPS_PER_DAY)
    daily = _CLOUD_DAILY_SD * _ar1(rng, n_days, _CLOUD_DAILY_PHI)
    season = _CLOUD_WINTER_EXTRA * np.cos(2 * np.pi * (local.day_of_year - 15) / 365)
    logit = (
        _CLOUD_MEAN + season
        + np.repeat(daily, _STEPS_PER_DAY)[:n_steps]
        + _CLOUD_STEP_SD * _ar1(rng, n_steps, _CLOUD_STEP_PHI)
    )
    cloud_fraction = 1 / (1 + np.exp(-logit))
    clear_sky_index = 1 - 0.75 * cloud_fraction**3.4
    return PV_PEAK_W * PV_PERFORMANCE_RATIO * _clear_sky_poa_w_m2(mid_s) / 1000 * clear_sky_index


# --- Hot-water draws -------------------------------------------------------------------

DAILY_DRAW_L = 190.0  # long-run mean, matching the paper's training data
_DRAW_WEEKEND_FACTOR = 1.3  # more people at home, baths
_DRAW_SHAPE = 4.0  # gamma shape of single draw volumes (coefficient of variation 0.5)
# Draw kinds: (events per weekday, relative mean volume, (from_h, to_h, weight) local windows).
_DRAW_KINDS = (
    (2.0, 40.0, ((6.5, 8.0, 1.0),)),  # morning showers
    (1.0, 40.0, ((18.0, 22.0, 1.0),)),  # evening shower or bath
    (2.0, 10.0, ((18.0, 22.0, 1.0),)),  # dishes, cleaning
    (5.0, 3.0, ((8.0, 18.0, 1.0),)),  # hand washing, small kitchen draws
)
_DRAW_WEEK_MEAN_FACTOR = (5 + 2 * _DRAW_WEEKEND_FACTOR) / 7
# Volumes are scaled so the expected daily total equals DAILY_DRAW_L exactly.
_DRAW_VOLUME_SCALE = DAILY_DRAW_L / (
    _DRAW_WEEK_MEAN_FACTOR * sum(per_day * volume for per_day, volume, _ in _DRAW_KINDS)
)


def _draw_l(rng: np.random.Generator, local: LocalTime) -> np.ndarray:
    """Litres drawn per step; every draw is booked whole in the step it starts in."""
    draw = np.zeros_like(local.hour)
    for per_day, volume_l, windows in _DRAW_KINDS:
        counts = event_counts(rng, local, (per_day, per_day * _DRAW_WEEKEND_FACTOR), windows)
        # A sum of n gamma(k, theta) volumes is gamma(n k, theta); n = 0 gives exactly 0.
        theta = volume_l * _DRAW_VOLUME_SCALE / _DRAW_SHAPE
        busy = counts > 0  # gamma(0) is 0 without a draw from the stream: the same sums, fewer calls
        draw[busy] += rng.gamma(_DRAW_SHAPE * counts[busy], theta)
    return draw


def _draw_l_by_events(rng: np.random.Generator, local: LocalTime) -> np.ndarray:
    """_draw_l's model drawn per event (ewh_sim.load.event_steps), each draw's gamma(k, theta)
    volume booked in its step: the same distribution per step (a sum of n such volumes is
    gamma(n k, theta)), not the same series for a seed, with ~10 draws a day instead of one
    gamma per step and kind."""
    steps, volumes = [], []
    for per_day, volume_l, windows in _DRAW_KINDS:
        steps.append(event_steps(rng, local, (per_day, per_day * _DRAW_WEEKEND_FACTOR), windows))
        volumes.append(rng.gamma(_DRAW_SHAPE, volume_l * _DRAW_VOLUME_SCALE / _DRAW_SHAPE, steps[-1].size))
    return np.bincount(np.concatenate(steps), weights=np.concatenate(volumes), minlength=local.hour.size)


def draw_l(rng: np.random.Generator, local: LocalTime, daily_l: float = DAILY_DRAW_L) -> np.ndarray:
    """Litres drawn per step by the default house's draw model with an expected `daily_l` L/day:
    its volumes scaled (the model's expected daily total is DAILY_DRAW_L by construction), drawn
    per event (_draw_l_by_events): step resolution and ~4,000 events a year, so far cheaper than
    ewh_sim.dhw's per-minute draws (the fleet's houses)."""
    if not daily_l > 0:
        raise ValueError(f"daily_l must be > 0 L/day, got {daily_l!r}")
    return _draw_l_by_events(rng, local) * (daily_l / DAILY_DRAW_L)


# --- Built-in houses -------------------------------------------------------------------

DEFAULT_START = datetime(2021, 10, 1, tzinfo=LOCAL_TZ)  # the paper's test phase starts 1 October
DEFAULT_DAYS = 365  # the default house is one generated year; shorter runs take its first days


def default_house(start: datetime | None = None, days: int = DEFAULT_DAYS, seed: int = 0) -> HouseholdData:
    """Synthetic Flemish household resembling the paper's training data; deterministic per seed.

    One fixed year per (start, seed): `days` cuts its first days, so a 7-day run sees exactly the
    first week of the year run (the generators draw per year, not per requested length).
    """
    if start is None:
        start = DEFAULT_START
    if start.tzinfo is None or start.utcoffset() is None:
        raise ValueError(f"start must be timezone-aware, got {start!r}")
    if isinstance(days, bool) or not isinstance(days, int) or not 1 <= days <= DEFAULT_DAYS:
        raise ValueError(f"days must be an integer in 1..{DEFAULT_DAYS} (the default house is one "
                         f"year), got {days!r}")
    year = _default_year(start.timestamp(), seed)
    return year if days == DEFAULT_DAYS else year.window(0, days * _STEPS_PER_DAY)


@lru_cache(maxsize=4)
def _default_year(start_s: float, seed: int) -> HouseholdData:
    local = local_time(start_s, DEFAULT_DAYS * _STEPS_PER_DAY)
    # Independent streams, so changing one model does not reshuffle the others.
    pv_rng, load_rng, draw_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3)
    )
    return HouseholdData(
        name="default",
        start_s=start_s,
        pv_w=_pv_w(pv_rng, start_s, local),
        load_w=load_w(load_rng, local),
        draw_l=_draw_l(draw_rng, local),
        inverter_w=PV_PEAK_W,
    )
