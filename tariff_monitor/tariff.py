"""Flemish capacity tariff of Peirelinck et al. (Sect. "Tariff Design" and the MDP).

Equation numbers refer to the paper: Eq. 1 monthly mean peak (MMP), Eq. 2 capacity
fee, Eq. 3 yearly bill, Eq. 5 net power, Eq. 6 EWH self-consumption.
Pure Python + numpy so the ROS node and the in-process simulation share one meter.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from datetime import datetime
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import numpy as np

_J_PER_KWH = 3.6e6
_SCALARS = frozenset((float, int, np.float64))  # what TariffMeter.add takes on its scalar path


def _scalar_or_array(values: np.ndarray):
    """Return a Python float for 0-d results so scalar callers get scalars back."""
    return float(values) if values.ndim == 0 else values


def net_power_w(p_ewh_w, p_load_w, p_pv_w):
    """Eq. 5: P_net = P_ewh + P_D - P_PV; positive is grid offtake, negative injection."""
    net_w = (
        np.asarray(p_ewh_w, dtype=np.float64)
        + np.asarray(p_load_w, dtype=np.float64)
        - np.asarray(p_pv_w, dtype=np.float64)
    )
    return _scalar_or_array(net_w)


def ewh_self_consumption_w(p_ewh_w, p_load_w, p_pv_w):
    """Eq. 6: P_sc = min(max(0, P_PV - P_D), P_ewh), the EWH power covered by PV surplus."""
    surplus_w = np.maximum(
        0.0, np.asarray(p_pv_w, dtype=np.float64) - np.asarray(p_load_w, dtype=np.float64)
    )
    return _scalar_or_array(np.minimum(surplus_w, np.asarray(p_ewh_w, dtype=np.float64)))


def _is_real(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


@dataclass(frozen=True)
class TariffParams:
    """Prices of Eq. 3 and the rules of Eq. 1; all prices exclude VAT, as the paper does.

    The energy and tax defaults are approximate Flemish 2023-24 residential values; the
    paper gives only lambda_P. Override them per contract / distribution area.
    """

    # lambda_P (Eq. 2): the paper's average over the Flemish DNOs.
    capacity_price_eur_per_kw_year: float = 47.78
    # Eq. 1: every month counts with at least 2.5 kW (VREG tariff design).
    peak_floor_kw: float = 2.5
    # lambda_E: ~0.12 EUR/kWh commodity (typical 2023-24 variable residential contract,
    # VREG price comparison) + ~0.08 EUR/kWh energy-based grid part (Fluvius 2024
    # distribution kWh fee incl. public-service obligations, plus Elia transmission).
    energy_price_eur_per_kwh: float = 0.20
    # lambda_tax^E: federal special excise on residential electricity since the
    # April 2023 energy-tax reform (~0.0503 EUR/kWh) + federal energy contribution
    # (~0.0020 EUR/kWh).
    energy_tax_eur_per_kwh: float = 0.0524
    # lambda_tax: per-year fixed part, ~60 EUR supplier fixed fee + ~17 EUR Fluvius
    # data-management fee, rounded. The paper notes it does not depend on control.
    fixed_tax_eur_per_year: float = 80.0
    # The paper ignores injection revenue; a positive value credits injected energy.
    injection_price_eur_per_kwh: float = 0.0
    # Eq. 1 averages the month peaks of the last 12 months.
    mmp_window_months: int = 12
    # Months are local calendar months of the meter.
    timezone: str = "Europe/Brussels"

    def __post_init__(self) -> None:
        for name in (
            "capacity_price_eur_per_kw_year",
            "peak_floor_kw",
            "energy_price_eur_per_kwh",
            "energy_tax_eur_per_kwh",
            "fixed_tax_eur_per_year",
            "injection_price_eur_per_kwh",
        ):
            value = getattr(self, name)
            if not _is_real(value) or not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        window = self.mmp_window_months
        if not isinstance(window, numbers.Integral) or isinstance(window, bool) or window < 1:
            raise ValueError(f"mmp_window_months must be an integer >= 1, got {window!r}")
        try:
            ZoneInfo(self.timezone)
        except (ZoneInfoNotFoundError, ValueError, TypeError, OSError):
            raise ValueError(
                f"timezone must be a known IANA time zone, got {self.timezone!r}"
            ) from None


@dataclass(frozen=True)
class Bill:
    """Eq. 3 split into its terms: total = energy + capacity + energy_tax + fixed_tax - injection_credit."""

    energy_eur: float
    capacity_eur: float
    energy_tax_eur: float
    fixed_tax_eur: float
    injection_credit_eur: float
    total_eur: float


@dataclass
class _Month:
    """Running state of one local calendar month: enough for Eq. 1 and the proration."""

    length_s: float
    max_offtake_w: float = 0.0
    intervals: int = 0


def _running_sum(total: float, values: np.ndarray) -> float:
    """Add left to right (np.cumsum, not pairwise np.sum) so that add() one interval at
    a time and add_many() in one call give bit-identical totals."""
    return float(np.cumsum(np.concatenate(([total], values)))[-1])


class TariffMeter:
    """Streaming accumulator of quarter-hour metering; the ROS tariff monitor node and the
    in-process simulation both use it.

    Each interval starts at a UTC epoch stamp and belongs to the local calendar month
    (``params.timezone``) of that start. Only per-month peaks and counts and a few sums
    are kept, so a year of intervals costs little memory.

    Billing rule: Eq. 3 is a yearly bill. For a run covering other than 12 whole months
    the capacity fee (Eq. 2) and the fixed tax are prorated by ``covered_year_fraction``
    (metered share of each month's length, summed over months, divided by 12), while
    the energy terms use the energy actually metered. A run of 12 whole months thus
    gives exactly Eq. 3; a 14-month run pays 14/12 of a year of capacity at the MMP of
    its last 12 months.
    """

    def __init__(self, params: TariffParams = TariffParams(), step_s: float = 900.0):
        if not _is_real(step_s) or not math.isfinite(step_s) or step_s <= 0:
            raise ValueError(f"step_s must be a finite number > 0, got {step_s!r}")
        self._params = params
        self._step_s = float(step_s)
        self._kwh_per_w = self._step_s / _J_PER_KWH
        self._tz = ZoneInfo(params.timezone)
        self._months: dict[str, _Month] = {}
        self._month: tuple[str, float, float] | None = None  # add()'s last local month, its bounds
        self._last_stamp_s: float | None = None
        self._offtake_kwh = 0.0
        self._injection_kwh = 0.0
        self._ewh_kwh = 0.0
        self._self_consumed_kwh = 0.0

    def add(self, stamp_s: float, p_ewh_w: float, p_load_w: float, p_pv_w: float) -> None:
        """Meter one interval starting at UTC epoch ``stamp_s`` with mean powers in W.

        The same float64 operations as ``add_many`` on one interval, in scalars (a step of the
        closed loop calls this; ~30 numpy calls cost more than the loop's other work); any input
        that fails a check goes through ``add_many``, which raises its error.
        """
        last = self._last_stamp_s
        if _SCALARS.issuperset(map(type, (stamp_s, p_ewh_w, p_load_w, p_pv_w))):
            s, ewh_w, load_w, pv_w = float(stamp_s), float(p_ewh_w), float(p_load_w), float(p_pv_w)
        else:
            s = ewh_w = load_w = pv_w = math.nan
        if not (math.isfinite(s) and math.isfinite(ewh_w) and math.isfinite(load_w)
                and math.isfinite(pv_w) and (last is None or s > last)):
            self.add_many([stamp_s], [p_ewh_w], [p_load_w], [p_pv_w])
            return
        k = self._kwh_per_w
        net_w = ewh_w + load_w - pv_w  # Eq. 5
        offtake_w = net_w if net_w >= 0.0 else 0.0
        self._offtake_kwh += offtake_w * k
        self._injection_kwh += (-net_w if -net_w >= 0.0 else 0.0) * k
        self._ewh_kwh += ewh_w * k
        surplus_w = pv_w - load_w if pv_w - load_w >= 0.0 else 0.0  # Eq. 6
        self._self_consumed_kwh += (surplus_w if surplus_w <= ewh_w else ewh_w) * k
        month = self._month
        if month is None or not month[1] <= s < month[2]:
            month = self._month = self._local_months(s, s)[0]
        label, start_s, end_s = month
        running = self._months.get(label)
        if running is None:
            running = self._months[label] = _Month(length_s=end_s - start_s)
        if offtake_w > running.max_offtake_w:
            running.max_offtake_w = offtake_w
        running.intervals += 1
        self._last_stamp_s = s

    def add_many(self, stamps_s, p_ewh_w, p_load_w, p_pv_w) -> None:
        """Meter consecutive intervals at once (vectorised path behind ``add``).

        Stamps must be finite and strictly increasing across all calls; powers must be
        finite and broadcast to the stamps' shape. Everything is checked before any
        state changes, so a rejected batch leaves the meter untouched.
        """
        stamps = np.asarray(stamps_s, dtype=np.float64)
        if stamps.ndim != 1:
            raise ValueError(f"stamps_s must be 1-D, got shape {stamps.shape}")
        self._check_finite("stamps_s", stamps)
        if stamps.size and self._last_stamp_s is not None and stamps[0] <= self._last_stamp_s:
            self._raise_not_increasing(stamps, 0, self._last_stamp_s)
        not_after = np.flatnonzero(np.diff(stamps) <= 0)
        if not_after.size:
            i = int(not_after[0]) + 1
            self._raise_not_increasing(stamps, i, stamps[i - 1])
        powers = {}
        for name, values in (("p_ewh_w", p_ewh_w), ("p_load_w", p_load_w), ("p_pv_w", p_pv_w)):
            array = np.asarray(values, dtype=np.float64)
            try:
                array = np.broadcast_to(array, stamps.shape)
            except ValueError:
                raise ValueError(
                    f"{name} has shape {array.shape}, not broadcastable to stamps_s "
                    f"shape {stamps.shape}"
                ) from None
            self._check_finite(name, array)
            powers[name] = array
        if stamps.size == 0:
            return

        ewh_w, load_w, pv_w = powers["p_ewh_w"], powers["p_load_w"], powers["p_pv_w"]
        net_w = net_power_w(ewh_w, load_w, pv_w)
        offtake_w = np.maximum(net_w, 0.0)
        self._offtake_kwh = _running_sum(self._offtake_kwh, offtake_w * self._kwh_per_w)
        self._injection_kwh = _running_sum(
            self._injection_kwh, np.maximum(-net_w, 0.0) * self._kwh_per_w
        )
        self._ewh_kwh = _running_sum(self._ewh_kwh, ewh_w * self._kwh_per_w)
        self._self_consumed_kwh = _running_sum(
            self._self_consumed_kwh,
            ewh_self_consumption_w(ewh_w, load_w, pv_w) * self._kwh_per_w,
        )
        for label, start_s, end_s in self._local_months(stamps[0], stamps[-1]):
            lo, hi = np.searchsorted(stamps, [start_s, end_s], side="left")
            if hi == lo:
                continue
            month = self._months.setdefault(label, _Month(length_s=end_s - start_s))
            month.max_offtake_w = max(month.max_offtake_w, float(offtake_w[lo:hi].max()))
            month.intervals += int(hi - lo)
        self._last_stamp_s = float(stamps[-1])

    @staticmethod
    def _raise_not_increasing(stamps: np.ndarray, i: int, previous_s: float) -> None:
        raise ValueError(
            f"stamps_s[{i}] = {float(stamps[i])!r} is not after the previous stamp "
            f"{float(previous_s)!r}; stamps must be strictly increasing"
        )

    @staticmethod
    def _check_finite(name: str, values: np.ndarray) -> None:
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"{name}[{i}] = {float(values[i])!r} is not finite")

    def _local_months(self, first_s: float, last_s: float):
        """(label, start_s, end_s) of each local calendar month from first_s to last_s."""
        first = datetime.fromtimestamp(first_s, self._tz)
        last = datetime.fromtimestamp(last_s, self._tz)
        year, month = first.year, first.month
        start_s = datetime(year, month, 1, tzinfo=self._tz).timestamp()
        months = []
        while (year, month) <= (last.year, last.month):
            next_year, next_month = (year + 1, 1) if month == 12 else (year, month + 1)
            end_s = datetime(next_year, next_month, 1, tzinfo=self._tz).timestamp()
            months.append((f"{year:04d}-{month:02d}", start_s, end_s))
            year, month, start_s = next_year, next_month, end_s
        return months

    def _floored_kw(self, month: _Month) -> float:
        return max(self._params.peak_floor_kw, month.max_offtake_w / 1000.0)

    @property
    def month_peak_kw(self) -> float:
        """Latest month's peak net offtake, floored (inner max of Eq. 1); the floor if empty."""
        if not self._months:
            return self._params.peak_floor_kw
        return self._floored_kw(next(reversed(self._months.values())))

    @property
    def monthly_peaks_kw(self) -> list[tuple[str, float]]:
        """Floored peak of every month metered so far, oldest first, as ("YYYY-MM", kW)."""
        return [(label, self._floored_kw(month)) for label, month in self._months.items()]

    @property
    def mmp_kw(self) -> float:
        """Eq. 1: mean of the floored peaks of the last ``mmp_window_months`` metered months.

        The paper's sum from m-12 to m has 13 terms over a divisor of 12; we take the
        last 12 months including the current one, as the VREG/Fluvius rule does. A run
        shorter than the window averages the months it has, as the Flemish DNO does for
        a connection with less history. Months without any interval are not counted.
        The floor if nothing was metered yet.
        """
        peaks_kw = [peak for _, peak in self.monthly_peaks_kw[-self._params.mmp_window_months:]]
        if not peaks_kw:
            return self._params.peak_floor_kw
        return sum(peaks_kw) / len(peaks_kw)

    @property
    def offtake_kwh(self) -> float:
        """Grid offtake E of Eq. 3: sum of max(P_net, 0) over the intervals."""
        return self._offtake_kwh

    @property
    def injection_kwh(self) -> float:
        """Grid injection: sum of max(-P_net, 0) over the intervals."""
        return self._injection_kwh

    @property
    def ewh_kwh(self) -> float:
        return self._ewh_kwh

    @property
    def self_consumed_kwh(self) -> float:
        """EWH energy covered by PV surplus, Eq. 6 summed over the intervals."""
        return self._self_consumed_kwh

    @property
    def self_consumption_ratio(self) -> float:
        """Share of the EWH energy that was PV surplus; 0.0 when the EWH used nothing."""
        if self._ewh_kwh == 0:
            return 0.0
        return self._self_consumed_kwh / self._ewh_kwh

    @property
    def covered_year_fraction(self) -> float:
        """Metered share of each month's true local length (DST included), summed, / 12.

        Twelve whole months give exactly 1.0; used to prorate the yearly terms of Eq. 3.
        """
        return (
            sum(m.intervals * self._step_s / m.length_s for m in self._months.values()) / 12.0
        )

    def bill(self) -> Bill:
        """Eq. 3 with Eq. 2 prorated by ``covered_year_fraction`` (see class docstring)."""
        p = self._params
        fraction = self.covered_year_fraction
        terms = {
            "energy_eur": p.energy_price_eur_per_kwh * self._offtake_kwh,
            "capacity_eur": p.capacity_price_eur_per_kw_year * self.mmp_kw * fraction,
            "energy_tax_eur": p.energy_tax_eur_per_kwh * self._offtake_kwh,
            "fixed_tax_eur": p.fixed_tax_eur_per_year * fraction,
            "injection_credit_eur": p.injection_price_eur_per_kwh * self._injection_kwh,
        }
        total_eur = (
            terms["energy_eur"]
            + terms["capacity_eur"]
            + terms["energy_tax_eur"]
            + terms["fixed_tax_eur"]
            - terms["injection_credit_eur"]
        )
        return Bill(**terms, total_eur=total_eur)
