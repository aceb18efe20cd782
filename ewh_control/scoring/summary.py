"""A run's per-step trace and its summary: how every run is scored, ROS or in-process.

`Trace` holds the contract's record fields per step (the launcher's collector fills it from the
topics, `ewh_control.simulation` from its own loop); `summarize` meters it (Eq. 5, 6, 1-3) and
counts comfort violations and the steps the agent did not decide. The optimum, the experiment
and `analyze` score with the same functions, so no two places compute a bill.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from ewh_sim.comfort import ComfortBand
from ewh_sim.household import HouseholdData
from ewh_sim.tank import TankParams
from msg_schemas.contract import DecidedBy
from tariff_monitor.tariff import TariffMeter, TariffParams


@dataclass
class Trace:
    """Per-step record of a run; field names match the contract's record fields."""

    stamp_s: np.ndarray
    pv_w: np.ndarray
    load_w: np.ndarray
    draw_l: np.ndarray
    f_e: np.ndarray
    f_p_w: np.ndarray
    t_top_c: np.ndarray
    t_bottom_c: np.ndarray
    t_backup_c: np.ndarray
    t_mean_c: np.ndarray
    u: np.ndarray
    u_policy: np.ndarray
    fallback: np.ndarray
    p_ewh_w: np.ndarray
    t_outlet_c: np.ndarray
    cutout: np.ndarray
    u_applied: np.ndarray
    decided_by: np.ndarray  # msg_schemas.contract.DecidedBy

    @classmethod
    def empty(cls, n: int) -> "Trace":
        return cls(**{f.name: np.full(n, np.nan) for f in fields(cls)})

    def set_step(self, k: int, values: dict[str, float]) -> None:
        """Fill step k from any mapping with (some of) the trace's field names."""
        arrays = vars(self)  # the fields, and nothing else
        for name, value in values.items():
            array = arrays.get(name)
            if array is not None:
                array[k] = value

    def __len__(self) -> int:
        return len(self.stamp_s)


def meter_trace(trace: Trace, params: TariffParams, step_s: float) -> TariffMeter:
    """Meter a whole trace (how the summary is computed for any run, ROS or in-process)."""
    meter = TariffMeter(params, step_s=step_s)
    meter.add_many(trace.stamp_s, trace.p_ewh_w, trace.load_w, trace.pv_w)
    return meter



def summarize(trace: Trace, meter: TariffMeter, band: ComfortBand, step_s: float,
              tap_c: float = TankParams().tap_c) -> dict:
    """Run metrics: energy, monthly peaks, MMP, bill, self-consumption, comfort violations, and
    the steps the agent did not decide (DecidedBy: published again, or the backup's).

    A comfort violation is a step in which hot water was drawn below T_min at the outlet;
    `cold_tap_l` the litres drawn while the outlet was below the tap's `tap_c` (the mixing valve
    then cannot deliver it: cold water at the tap itself).
    """
    h = step_s / 3600.0
    drawn = trace.draw_l > 0
    bill = meter.bill()
    return {
        "steps": len(trace),
        "days": len(trace) * step_s / 86400.0,
        "ewh_kwh": float(np.nansum(trace.p_ewh_w) * h / 1000.0),
        "load_kwh": float(np.nansum(trace.load_w) * h / 1000.0),
        "pv_kwh": float(np.nansum(trace.pv_w) * h / 1000.0),
        "draw_l_per_day": float(np.nansum(trace.draw_l) / (len(trace) * step_s / 86400.0)),
        "offtake_kwh": meter.offtake_kwh,
        "injection_kwh": meter.injection_kwh,
        "monthly_peaks_kw": meter.monthly_peaks_kw,
        "mmp_kw": meter.mmp_kw,
        "bill_eur": {name: getattr(bill, name) for name in bill.__dataclass_fields__},
        "self_consumed_kwh": meter.self_consumed_kwh,
        "self_consumption_ratio": meter.self_consumption_ratio,
        "comfort_violations": int(np.sum(drawn & (trace.t_outlet_c < band.t_min_c))),
        "cold_tap_l": float(np.sum(trace.draw_l[drawn & (trace.t_outlet_c < tap_c)])),
        "fallback_steps": int(np.nansum(trace.fallback)),
        "cutout_steps": int(np.nansum(trace.cutout)),
        "asked_again_steps": int(np.sum(trace.decided_by == DecidedBy.ASKED_AGAIN)),
        "backup_steps": int(np.sum(trace.decided_by == DecidedBy.BACKUP)),
    }


def undecided_steps(summary: dict) -> str:
    """What a run's steps not decided by the agent were, or "" when the agent decided every one
    (None counts: a recording from before /ewh/power said who decided)."""
    if summary.get("backup_steps", 0) is None:
        return "not recorded who decided each step (/ewh/power without decided_by)"
    parts = [f"{summary[key]} step(s) {what}" for key, what in (
        ("asked_again_steps", "decided only after the plant published them again"),
        ("backup_steps", "decided by the plant's backup H (Eq. 10), not the agent")) if summary.get(key)]
    return "; ".join(parts)


def format_summary(summary: dict) -> str:
    """Human-readable summary for the launcher's terminal output."""
    b = summary["bill_eur"]
    lines = [
        f"steps {summary['steps']} ({summary['days']:.1f} days)",
        f"energy: EWH {summary['ewh_kwh']:.1f} kWh, load {summary['load_kwh']:.1f} kWh, "
        f"PV {summary['pv_kwh']:.1f} kWh, grid offtake {summary['offtake_kwh']:.1f} kWh, "
        f"injection {summary['injection_kwh']:.1f} kWh; hot water {summary['draw_l_per_day']:.1f} L/day",
        "monthly peaks [kW]: " + ", ".join(f"{m} {p:.2f}" for m, p in summary["monthly_peaks_kw"]),
        f"MMP {summary['mmp_kw']:.3f} kW",
        f"bill {b['total_eur']:.2f} EUR (energy {b['energy_eur']:.2f}, capacity {b['capacity_eur']:.2f}, "
        f"energy tax {b['energy_tax_eur']:.2f}, fixed {b['fixed_tax_eur']:.2f}, "
        f"injection credit {b['injection_credit_eur']:.2f})",
        f"EWH self-consumption {summary['self_consumed_kwh']:.1f} kWh, "
        f"ratio {summary['self_consumption_ratio']:.3f}",
        f"comfort violations {summary['comfort_violations']} steps "
        f"({summary.get('cold_tap_l', float('nan')):.0f} L drawn below the tap's 40 C); fallback steps "
        f"{summary['fallback_steps']}; safety cut-out steps {summary['cutout_steps']}",
        "lockstep: " + (undecided_steps(summary) or "the agent decided every step, as first asked"),
    ]
    if "steps_per_s" in summary:
        lines.append(f"simulation speed {summary['steps_per_s']:.0f} steps/s ({summary['mode']})")
    return "\n".join(lines)


def summarize_arrays(house: HouseholdData, trace: dict[str, np.ndarray], band: ComfortBand,
                     tariff: TariffParams, tank: TankParams) -> dict:
    """summarize() of a run kept as per-step arrays (the vectorised env's TRACE_FIELDS of one
    house), with the house's inputs as the plant admits them: how the experiment and the
    optimum score a schedule exactly as any launcher run is scored."""
    n = len(house)
    t = Trace.empty(n)
    t.stamp_s[:] = house.start_s + house.step_s * np.arange(n)
    t.pv_w[:], t.load_w[:] = house.pv_w, house.load_w
    t.draw_l[:] = np.minimum(house.draw_l, tank.max_draw_l_per_step)  # what the plant admits
    for name, values in trace.items():
        getattr(t, name)[:] = values
    return summarize(t, meter_trace(t, tariff, house.step_s), band, house.step_s, tank.tap_c)
