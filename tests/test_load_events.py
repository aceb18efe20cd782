"""The fleet's generators drawn per event (ewh_sim.load.load_w_by_events, ewh_sim.household.
draw_l): the same model as the per-minute load_w and the per-step _draw_l, in distribution."""

import numpy as np
import pytest

from ewh_sim import household, load
from ewh_sim.household import DEFAULT_START

DAYS, HOUSES = 56, 80  # eight weeks of a winter: both generators' time-of-day and weekend terms


@pytest.fixture(scope="module")
def local():
    return load.local_time(DEFAULT_START.timestamp() + 60 * 86400, DAYS * 96)


def _hourly(series: np.ndarray) -> np.ndarray:
    """(houses x days, 24): each house-day's mean per hour of the series' days."""
    return series.reshape(series.shape[0], DAYS, 24, 4).mean(axis=3).reshape(-1, 24)


def _same_mean(a: np.ndarray, b: np.ndarray, sigmas: float = 4.0) -> None:
    """Column means of two samples of rows agree within `sigmas` standard errors of their difference."""
    se = np.sqrt(a.var(axis=0, ddof=1) / len(a) + b.var(axis=0, ddof=1) / len(b))
    diff = np.abs(a.mean(axis=0) - b.mean(axis=0))
    assert np.all(diff <= sigmas * se), (diff / np.maximum(se, 1e-300)).max()


@pytest.fixture(scope="module")
def loads(local):
    size = 1.4
    minute = np.array([load.load_w(np.random.default_rng(s), local, size) for s in range(HOUSES)])
    events = np.array([load.load_w_by_events(np.random.default_rng(10_000 + s), local, size)
                       for s in range(HOUSES)])
    return size, minute, events


def test_step_means_are_the_per_minute_series_averaged():
    """Switches anywhere, at the horizon too: the per-step computation is _appliances_w's mean."""
    rng = np.random.default_rng(1)
    n_steps = 40
    begin = rng.integers(0, 15 * n_steps + 1, 300)
    end = np.minimum(begin + rng.integers(1, 90, begin.size), 15 * n_steps)
    power = rng.uniform(100.0, 2500.0, begin.size)
    minute, change = np.r_[begin, end], np.r_[power, -power]
    per_minute = np.cumsum(np.bincount(minute, weights=change, minlength=15 * n_steps + 1)[:-1])
    expected = np.maximum(per_minute.reshape(n_steps, 15).mean(axis=1), 0.0)
    np.testing.assert_allclose(load.step_means(minute, change, n_steps), expected, rtol=0, atol=1e-9)


def test_event_steps_have_the_rates_of_event_counts(local):
    """Counts per step of the per-event draw: mean = event_counts' Poisson rate, in every step."""
    per_day, windows, scale, n = (3.0, 4.0), ((6.5, 9.0, 3.0), (17.0, 22.0, 2.0)), 1.5, 400
    rng = np.random.default_rng(2)
    counts = np.zeros(local.hour.size)
    for _ in range(n):
        counts += np.bincount(load.event_steps(rng, local, per_day, windows, scale), minlength=local.hour.size)
    rate = scale * np.where(local.weekend, per_day[1], per_day[0]) * load.window_density(local.hour, windows)
    assert np.all(counts[rate == 0] == 0)
    inside = rate > 0
    z = (counts[inside] / n - rate[inside]) / np.sqrt(rate[inside] / n)  # Poisson: variance = mean
    assert abs(z.mean()) < 4 / np.sqrt(z.size) and 0.8 < z.std() < 1.2
    assert counts.sum() / n == pytest.approx(rate.sum(), rel=4 / np.sqrt(rate.sum() * n))


def test_load_by_events_has_the_expected_energy(local, loads):
    """Mean energy of the houses = expected_kwh (what size_for_kwh inverts), within sampling error."""
    size, minute, events = loads
    target = load.expected_kwh(local, size)
    for sample in (minute, events):
        kwh = sample.sum(axis=1) * load.STEP_S / 3.6e6
        assert abs(kwh.mean() - target) < 4 * kwh.std(ddof=1) / np.sqrt(len(kwh)), (kwh.mean(), target)
    big = load.size_for_kwh(local, 2 * load.expected_kwh(local, 1.0))
    kwh = [load.load_w_by_events(np.random.default_rng(s), local, big).sum() * load.STEP_S / 3.6e6 for s in range(20)]
    assert np.mean(kwh) == pytest.approx(2 * load.expected_kwh(local, 1.0), rel=0.03)


def test_load_by_events_has_the_per_minute_daily_shape_and_peaks(local, loads):
    """Per clock hour (the evening's too), the mean load and the mean daily quarter-hour peak of
    the per-event houses are those of the per-minute houses, within sampling error."""
    _, minute, events = loads
    _same_mean(_hourly(minute), _hourly(events))
    peaks = [s.reshape(-1, 96).max(axis=1)[:, None] for s in (minute, events)]
    _same_mean(*peaks)
    evening = (local.hour >= 17) & (local.hour < 22)
    _same_mean(*(s[:, evening].mean(axis=1)[:, None] for s in (minute, events)))
    assert load.load_w_by_events(np.random.default_rng(0), load.local_time(0.0, 96), 1.0).shape == (96,)


def test_draws_by_events_have_the_per_step_model_in_distribution(local):
    """draw_l (per event) against _draw_l (a gamma per step): the same mean per clock hour, the
    same share of steps with a draw, and the mean daily total asked for."""
    per_step = np.array([household._draw_l(np.random.default_rng(s), local) for s in range(HOUSES)])
    events = np.array([household.draw_l(np.random.default_rng(10_000 + s), local) for s in range(HOUSES)])
    _same_mean(_hourly(per_step), _hourly(events))
    _same_mean((per_step > 0).reshape(-1, 96).mean(axis=1)[:, None], (events > 0).reshape(-1, 96).mean(axis=1)[:, None])
    factor = np.where(local.weekend, household._DRAW_WEEKEND_FACTOR, 1.0).mean() / household._DRAW_WEEK_MEAN_FACTOR
    for sample in (per_step, events):
        daily = sample.sum(axis=1) / DAYS
        assert abs(daily.mean() - household.DAILY_DRAW_L * factor) < 4 * daily.std(ddof=1) / np.sqrt(HOUSES)
    half = household.draw_l(np.random.default_rng(3), local, household.DAILY_DRAW_L / 2)
    np.testing.assert_allclose(half, household._draw_l_by_events(np.random.default_rng(3), local) / 2, rtol=1e-15)
