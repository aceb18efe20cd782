"""Inflexible household load per 15-min step (W), and the local clock all behaviour follows.

The project's load model: an always-on base, occupant activity by local clock time, and
appliance runs (kettle, oven, washing machine, ...) placed per minute and averaged per step,
so quarter-hour peaks are as spiky as the capacity tariff sees them. It contains no electric
water heater and no electric shower (the EWH is the controlled device, simulated separately).
The series advances in uniform UTC steps; time-of-day behaviour follows Europe/Brussels clock
time, so a 23 h or 25 h daylight-saving day has 92 or 100 steps of local time.
`load_w` is the built-in houses' generator; `load_w_by_events` draws the same model per event
and averages per step without the per-minute series (the fleet study's many houses).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime
from zoneinfo import ZoneInfo

import numpy as np

STEP_S = 900
LOCAL_TZ = ZoneInfo("Europe/Brussels")

_MINUTES_PER_STEP = STEP_S // 60


def utc_offsets_s(stamps_s: np.ndarray) -> np.ndarray:
    """Europe/Brussels UTC offset (s) at each UTC epoch second, from zoneinfo."""
    return np.array(
        [datetime.fromtimestamp(t, LOCAL_TZ).utcoffset().total_seconds() for t in np.asarray(stamps_s).tolist()]
    )


def local_day_index(start_s: float, n_steps: int, step_s: float = STEP_S) -> np.ndarray:
    """Local calendar day of each step start, in days since 1970-01-01 (local midnight based)."""
    stamps_s = start_s + step_s * np.arange(n_steps)
    return np.floor((stamps_s + utc_offsets_s(stamps_s)) / 86400).astype(np.int64)


@dataclass(frozen=True)
class LocalTime:
    """Local clock features of each step's start, used for all behavioural timing."""

    hour: np.ndarray  # fractional local hour of day, 0 <= hour < 24
    weekend: np.ndarray  # bool, local Saturday or Sunday
    day_of_year: np.ndarray  # local day of year, 0-based
    # What the generators derive from the calendar alone (window densities, the activity
    # level), kept so that many households on one calendar compute it once (the fleet study).
    _derived: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def derived(self, key, compute):
        """compute(self), once per key: treat the result as read-only."""
        if key not in self._derived:
            self._derived[key] = compute(self)
        return self._derived[key]


def local_time(start_s: float, n_steps: int) -> LocalTime:
    """Per-step UTC offsets from zoneinfo, so daylight-saving switches land on the right step."""
    stamps_s = start_s + STEP_S * np.arange(n_steps)
    local_s = stamps_s + utc_offsets_s(stamps_s)
    local_day = np.floor(local_s / 86400).astype(np.int64)
    dates = local_day.astype("datetime64[D]")
    return LocalTime(
        hour=(local_s - local_day * 86400) / 3600,
        weekend=(local_day + 3) % 7 >= 5,  # 1970-01-01 was a Thursday (weekday 3)
        day_of_year=(dates - dates.astype("datetime64[Y]")).astype(np.int64),
    )


Windows = tuple[tuple[float, float, float], ...]  # (from_h, to_h, weight) on the local clock


def window_density(hour: np.ndarray, windows: Windows) -> np.ndarray:
    """Share of a day's events starting in each step, from weighted local clock windows."""
    total_weight = sum(w for _, _, w in windows)
    density = np.zeros_like(hour)
    for from_h, to_h, weight in windows:
        steps_in_window = (to_h - from_h) * 3600 / STEP_S
        inside = (hour >= from_h) & (hour < to_h)
        density[inside] += weight / total_weight / steps_in_window
    return density


def step_rate(local: LocalTime, per_day: tuple[float, float], windows: Windows) -> np.ndarray:
    """Expected event starts per step: a (weekday, weekend) daily rate spread over clock windows
    (computed once per calendar and appliance)."""
    return local.derived(("rate", per_day, windows), lambda t: np.where(t.weekend, per_day[1], per_day[0])
                         * window_density(t.hour, windows))


def event_counts(
    rng: np.random.Generator,
    local: LocalTime,
    per_day: tuple[float, float],
    windows: Windows,
) -> np.ndarray:
    """Poisson event starts per step, a (weekday, weekend) daily rate spread over clock windows."""
    lam = step_rate(local, per_day, windows)
    counts = np.zeros(lam.shape, np.int64)
    inside = lam > 0  # Poisson(0) is 0 without a draw from the stream: the same counts, fewer calls
    counts[inside] = rng.poisson(lam[inside])
    return counts


def event_steps(
    rng: np.random.Generator,
    local: LocalTime,
    per_day: tuple[float, float],
    windows: Windows,
    scale: float = 1.0,
) -> np.ndarray:
    """The steps of each event start of event_counts' process (rate x `scale`), sorted: the same
    Poisson process drawn per event instead of per step. Its count over the steps is Poisson with
    the rates' sum, and given the count the starts are independent, each in step k with
    probability rate_k / sum (the Poisson process's order statistics), so the counts per step it
    gives have event_counts' distribution; a draw per event (100-1,500 a year
    for an appliance) instead of one per step (35,040)."""
    cum = local.derived(("cumulative rate", per_day, windows),
                        lambda t: np.cumsum(step_rate(t, per_day, windows)))
    if not cum.size or not cum[-1] > 0:
        return np.zeros(0, np.int64)
    n = rng.poisson(scale * cum[-1])
    # u in (0, sum]: the first step whose cumulative rate reaches u (never a step of rate 0);
    # sorted first, so the steps come sorted and the search runs through `cum` in order
    u = np.sort(1.0 - rng.random(n)) * cum[-1]
    return np.searchsorted(cum, u, side="left")


_STANDBY_W = 135.0  # fridge, freezer, routers and standby, always on
# Occupant activity (lighting, TV, computers) by local clock: (from_h, to_h, weekday W, weekend W).
_ACTIVITY_W = (
    (0.0, 6.0, 20.0, 20.0),
    (6.0, 8.5, 200.0, 120.0),
    (8.5, 17.0, 60.0, 160.0),
    (17.0, 23.0, 350.0, 350.0),
    (23.0, 24.0, 100.0, 150.0),
)
_ACTIVITY_WINTER_EXTRA = 0.3  # relative: more lighting and indoor time in winter
_ACTIVITY_NOISE_SD = 0.35  # lognormal step-to-step scatter of the activity load


@dataclass(frozen=True)
class _Appliance:
    """An appliance run as consecutive phases of (power range W, duration range min)."""

    name: str
    per_day: tuple[float, float]  # expected runs on a weekday, on a weekend day
    windows: Windows
    phases: tuple[tuple[tuple[float, float], tuple[int, int]], ...]
    queue: str = ""  # runs of one queue (default: the appliance alone) follow each other, never overlap


_APPLIANCES = (
    _Appliance(  # kettle
        name="kettle",
        per_day=(3.0, 4.0),
        windows=((6.5, 9.0, 3.0), (10.0, 17.0, 1.5), (17.0, 22.0, 2.0)),
        phases=(((2000.0, 2400.0), (2, 4)),),
    ),
    _Appliance(  # microwave
        name="microwave",
        per_day=(1.0, 1.0),
        windows=((7.0, 9.0, 1.0), (12.0, 13.5, 1.0), (17.5, 20.0, 2.0)),
        phases=(((900.0, 1300.0), (2, 6)),),
    ),
    _Appliance(  # hob
        name="hob",
        per_day=(0.8, 0.9),
        windows=((11.5, 13.0, 1.0), (17.5, 19.5, 4.0)),
        phases=(((1500.0, 2500.0), (10, 30)),),
    ),
    _Appliance(  # oven: preheat, then bake with the thermostat cycling
        name="oven",
        per_day=(0.35, 0.6),
        windows=((11.5, 13.0, 1.0), (17.0, 19.5, 4.0)),
        phases=(((2200.0, 2800.0), (10, 15)), ((1000.0, 1400.0), (20, 50))),
    ),
    _Appliance(  # washing machine: heat the water, then tumble and spin
        name="washing machine",
        per_day=(0.5, 1.0),
        windows=((8.0, 12.0, 2.0), (12.0, 17.0, 1.0), (18.0, 21.0, 1.0)),
        phases=(((1800.0, 2200.0), (12, 20)), ((150.0, 300.0), (50, 80))),
        queue="wet",
    ),
    _Appliance(  # dishwasher: heat, wash, heat the rinse
        name="dishwasher",
        per_day=(0.7, 0.7),
        windows=((13.0, 15.0, 1.0), (19.5, 22.5, 4.0)),
        phases=(
            ((1800.0, 2200.0), (15, 25)),
            ((100.0, 200.0), (30, 45)),
            ((1800.0, 2200.0), (8, 15)),
        ),
        queue="wet",
    ),
    _Appliance(  # tumble dryer
        name="tumble dryer",
        per_day=(0.3, 0.6),
        windows=((9.0, 13.0, 1.0), (14.0, 20.0, 1.0)),
        phases=(((2000.0, 2600.0), (40, 70)),),
        queue="wet",
    ),
    _Appliance(  # hair dryer
        name="hair dryer",
        per_day=(0.7, 0.7),
        windows=((6.5, 8.5, 2.0), (19.0, 22.0, 1.0)),
        phases=(((1500.0, 2000.0), (3, 8)),),
    ),
)


def _activity_level_w(local: LocalTime) -> np.ndarray:
    """Expected activity load (W) per step: clock level times the winter extra."""
    level = np.zeros_like(local.hour)
    for from_h, to_h, weekday_w, weekend_w in _ACTIVITY_W:
        inside = (local.hour >= from_h) & (local.hour < to_h)
        level[inside] = np.where(local.weekend[inside], weekend_w, weekday_w)
    season = 1 + _ACTIVITY_WINTER_EXTRA * np.cos(2 * np.pi * (local.day_of_year - 15) / 365)
    return level * season


def _activity_w(rng: np.random.Generator, local: LocalTime, size: float) -> np.ndarray:
    sd = _ACTIVITY_NOISE_SD
    scatter = rng.lognormal(-sd * sd / 2, sd, local.hour.size)  # mean 1
    return size * local.derived("activity", _activity_level_w) * scatter


def _run_energy_j(appliance: _Appliance) -> float:
    """Expected energy of one run: each phase's mean power times its mean duration."""
    return sum((p_lo + p_hi) / 2 * (d_lo + d_hi) / 2 * 60 for (p_lo, p_hi), (d_lo, d_hi) in appliance.phases)


def _switches(rng: np.random.Generator, local: LocalTime, steps_of) -> tuple[np.ndarray, np.ndarray]:
    """Every appliance run's phases as (minute, power change W) switches, each phase's switch-on
    then switch-off, in appliance order; steps_of(appliance) gives its runs' start steps, sorted.

    An appliance runs once at a time, and a run whose start falls inside another run of its
    queue waits until that run ends (the household starts the dryer or the dishwasher after
    the washing machine, not beside it)."""
    n_minutes = local.hour.size * _MINUTES_PER_STEP
    runs = []  # per appliance: begin minute, then (power W, duration min) per phase
    for appliance in _APPLIANCES:
        steps = steps_of(appliance)
        begin = steps * _MINUTES_PER_STEP + rng.integers(0, _MINUTES_PER_STEP, steps.size)
        phases = [(rng.uniform(p_lo, p_hi, steps.size), rng.integers(d_lo, d_hi + 1, steps.size))
                  for (p_lo, p_hi), (d_lo, d_hi) in appliance.phases]
        runs.append((begin, phases))
    queues = [a.queue or a.name for a in _APPLIANCES]
    for queue in sorted(set(queues)):
        members = [i for i, q in enumerate(queues) if q == queue]
        _queue_runs([runs[i][0] for i in members], [sum(d for _, d in runs[i][1]) for i in members])
    minutes, changes = [], []
    for begin, phases in runs:
        for power, duration in phases:
            end = begin + duration
            minutes += [np.minimum(begin, n_minutes), np.minimum(end, n_minutes)]
            changes += [power, -power]
            begin = end
    return np.concatenate(minutes), np.concatenate(changes)


def _appliances_w(rng: np.random.Generator, local: LocalTime, size: float) -> np.ndarray:
    """Runs are placed per minute and then averaged per step, so short runs give partial peaks."""
    n_steps = local.hour.size
    n_minutes = n_steps * _MINUTES_PER_STEP
    minute, change = _switches(rng, local, lambda a: np.repeat(np.arange(n_steps), event_counts(
        rng, local, (size * a.per_day[0], size * a.per_day[1]), a.windows)))
    # bincount adds in input order, as the np.add.at calls of each phase in turn would: same sums
    power_change_w = np.bincount(minute, weights=change, minlength=n_minutes + 1)
    per_minute_w = np.cumsum(power_change_w[:-1])
    # Cumulative sums leave round-off of ~1e-12 W where runs end; it must not read as negative.
    return np.maximum(per_minute_w.reshape(n_steps, _MINUTES_PER_STEP).mean(axis=1), 0.0)


def _appliances_w_by_events(rng: np.random.Generator, local: LocalTime, size: float) -> np.ndarray:
    """_appliances_w's model with the runs' starts drawn per event (event_steps), averaged per
    step without the per-minute series (step_means)."""
    minute, change = _switches(rng, local, lambda a: event_steps(rng, local, a.per_day, a.windows, size))
    return step_means(minute, change, local.hour.size)


def step_means(minute: np.ndarray, change: np.ndarray, n_steps: int) -> np.ndarray:
    """Mean power (W) per step of switches (minute >= 0, power change W; at minute 15 x n_steps:
    none): what _appliances_w averages from the per-minute series, computed per step. A switch
    of c W at minute 15 j + r adds c (15 - r) / 15 to step j's mean and c to every later step's,
    so the means are a cumulative sum over the steps, less each switch's r / 15 share in its own."""
    step, offset = np.divmod(minute, _MINUTES_PER_STEP)
    whole = np.bincount(step, weights=change, minlength=n_steps + 1)[:n_steps]
    partial = np.bincount(step, weights=change * (offset / _MINUTES_PER_STEP), minlength=n_steps + 1)[:n_steps]
    return np.maximum(np.cumsum(whole) - partial, 0.0)  # round-off where runs end, as above


def _queue_runs(begins: list[np.ndarray], durations: list[np.ndarray]) -> None:
    """Delay, in place, each run that starts before the previous run of the queue has ended.

    In start order, start_k = max(begin_k, start_(k-1) + length_(k-1)); with L_k the lengths
    before run k, start_k - L_k = max over j <= k of (begin_j - L_j): a running maximum, in exact
    integers, so the same starts as the run-by-run loop."""
    begin = np.concatenate(begins)
    order = np.argsort(begin, kind="stable")
    lengths = np.concatenate(durations).astype(begin.dtype)[order]
    before = np.cumsum(lengths) - lengths
    begin[order] = before + np.maximum.accumulate(begin[order] - before)
    for part, start in zip(begins, np.cumsum([0] + [b.size for b in begins[:-1]])):
        part[:] = begin[start:start + part.size]


def expected_kwh(local: LocalTime, size: float = 1.0) -> float:
    """Expected energy (kWh) of `load_w` over the steps of `local`, computed without sampling."""
    energy_j = (_STANDBY_W + size * _activity_level_w(local)).sum() * STEP_S
    for appliance in _APPLIANCES:
        rate = np.where(local.weekend, appliance.per_day[1], appliance.per_day[0])
        runs = (size * rate * window_density(local.hour, appliance.windows)).sum()
        energy_j += runs * _run_energy_j(appliance)
    return energy_j / 3.6e6


def size_for_kwh(local: LocalTime, target_kwh: float) -> float:
    """Household size giving an expected `target_kwh`: occupants' activity and appliance runs
    scale with it, the always-on base and each appliance's power do not, so a large household
    has more runs rather than stronger appliances (and quarter-hour peaks grow far less than
    its energy)."""
    base_kwh = expected_kwh(local, 0.0)
    size = (target_kwh - base_kwh) / (expected_kwh(local, 1.0) - base_kwh)
    if not size > 0:
        raise ValueError(f"target_kwh={target_kwh!r} is below the always-on base of {base_kwh:.0f} kWh")
    return size


def load_w(rng: np.random.Generator, local: LocalTime, size: float = 1.0) -> np.ndarray:
    """Inflexible load (W) per step: base + activity + appliances, deterministic per generator.

    `size` scales occupant activity and the expected number of appliance runs (1 = the
    reference household of ~3.8 MWh a year); see `size_for_kwh`."""
    return _STANDBY_W + _activity_w(rng, local, size) + _appliances_w(rng, local, size)


def load_w_by_events(rng: np.random.Generator, local: LocalTime, size: float = 1.0) -> np.ndarray:
    """`load_w`'s model drawn per event (the fleet's houses): the same distribution of series,
    not the same series for a seed, ~6 times cheaper (docs/scale.md). The activity's scatter
    is drawn per step as load_w draws it; the appliance runs come from event_steps and are
    averaged per step without the per-minute series (_appliances_w_by_events)."""
    return _STANDBY_W + _activity_w(rng, local, size) + _appliances_w_by_events(rng, local, size)
