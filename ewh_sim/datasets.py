"""Shipped household datasets matching Table 1 of Peirelinck et al., and their command line.

``training`` (one year from 1 January 2021, local time) and ``house1`` .. ``house5`` (one year
from 1 October 2021, local time, as the paper's test data), and the held-out ``heldout1`` ..
``heldout3`` (from 1 October 2021, TRY region 7, other seeds; never used for tuning) each
combine three generators:
PV from pvlib on DWD TRY 2010 weather (``ewh_sim.pv``; Deutscher Wetterdienst, via demandlib;
region 5 for the test houses, region 1 for training, so training does not see the test weather),
the project's load model (``ewh_sim.load``), and DHWcalc-style draws
(``ewh_sim.dhw``). Each series is scaled to its Table 1 annual total; PV is scaled together
with its installation, so the recorded kWp and inverter limit P_inv describe the shipped series.
Files are deterministic zips of .npy arrays (fixed timestamps), so
``python -m ewh_sim.datasets generate`` reproduces them bit for bit.

    python -m ewh_sim.datasets generate [NAMES] [--check]
    python -m ewh_sim.datasets list
    python -m ewh_sim.datasets summary [NAMES]
    python -m ewh_sim.datasets plot NAME --out PATH.png [--first-day N]
"""

from __future__ import annotations

import argparse
import io
import json
import math
import sys
import zipfile
from collections.abc import Callable
from dataclasses import asdict, dataclass
from datetime import datetime
from functools import lru_cache, partial
from pathlib import Path

import numpy as np

from ewh_sim.household import HouseholdData, default_house
from ewh_sim.load import LOCAL_TZ, STEP_S, load_w, local_time, size_for_kwh, utc_offsets_s

DATA_DIR = Path(__file__).resolve().parent / "data"
_J_PER_KWH = 3.6e6
_DAYS = 365
_TRY_STATIONS = {1: "Bremerhaven", 5: "Essen", 7: "Kassel"}
_SOURCE = ("synthetic: PV pvlib on DWD TRY 2010 region {region} ({station}), Deutscher Wetterdienst, "
           "via demandlib; load ewh_sim.load; DHW DHWcalc-style ewh_sim.dhw; totals scaled to "
           "Peirelinck et al. Table 1")


@dataclass(frozen=True)
class DatasetSpec:
    """What a shipped dataset is generated from; PV kWp and P_inv are before the Table 1 scaling."""

    name: str
    start: str  # ISO local date, Europe/Brussels midnight
    seed: int
    draw_l_per_day: float  # Table 1 DHW consumption
    load_kwh: float  # Table 1 sum E^D
    pv_kwh: float  # Table 1 sum E^PV
    kwp: float
    inverter_w: float
    tilt_deg: float
    azimuth_deg: float  # clockwise from north, 180 = south
    losses: float = 0.14
    try_region: int = 5  # DWD TRY 2010 climate region of the weather (5 Essen, 1 Bremerhaven)


SPECS = {s.name: s for s in (
    # Training weather is not the test houses' weather: the North Sea coast's TRY, not Essen's.
    DatasetSpec("training", "2021-01-01", 1000, 188.93, 3781.55, 3766.76, 4.4, 4000.0, 35.0, 180.0,
                try_region=1),
    DatasetSpec("house1", "2021-10-01", 1001, 57.7, 2929.57, 7894.09, 9.5, 8000.0, 30.0, 165.0),
    DatasetSpec("house2", "2021-10-01", 1002, 116.06, 5966.85, 8269.54, 10.0, 8000.0, 35.0, 195.0),
    DatasetSpec("house3", "2021-10-01", 1003, 33.03, 3627.04, 7467.20, 9.0, 7500.0, 40.0, 180.0),
    DatasetSpec("house4", "2021-10-01", 1004, 29.05, 3761.71, 8296.90, 10.5, 8500.0, 25.0, 210.0),
    DatasetSpec("house5", "2021-10-01", 1005, 185.98, 5335.82, 7920.31, 9.5, 8000.0, 35.0, 150.0),
    # Held-out houses (issue #24): never used for a tuning choice. Other generator seeds and
    # another weather (TRY region 7, Kassel) than training and house1-5; sizes within Table 1's
    # range, orientations east to west of south.
    DatasetSpec("heldout1", "2021-10-01", 2001, 90.0, 4200.0, 6000.0, 7.0, 6000.0, 30.0, 180.0, try_region=7),
    DatasetSpec("heldout2", "2021-10-01", 2002, 150.0, 4800.0, 9000.0, 11.0, 9000.0, 35.0, 135.0, try_region=7),
    DatasetSpec("heldout3", "2021-10-01", 2003, 45.0, 3300.0, 5000.0, 6.0, 5000.0, 20.0, 240.0, try_region=7),
)}


def _spec(name: str) -> DatasetSpec:
    try:
        return SPECS[name]
    except KeyError:
        raise ValueError(f"unknown dataset {name!r}; known: {', '.join(SPECS)}") from None


def _start(spec: DatasetSpec) -> datetime:
    return datetime.fromisoformat(spec.start).replace(tzinfo=LOCAL_TZ)


def generate(name: str) -> tuple[dict[str, np.ndarray], dict]:
    """The arrays (float32 series, P_inv) and metadata of a shipped dataset, from its spec."""
    from ewh_sim.dhw import draws_l
    from ewh_sim.pv import pv_power_w

    spec = _spec(name)
    start = _start(spec)
    n = _DAYS * 86400 // STEP_S
    pv_seq, load_seq, draw_seq = np.random.SeedSequence(spec.seed).spawn(3)
    pv = pv_power_w(start, _DAYS, spec.kwp, spec.tilt_deg, spec.azimuth_deg, spec.losses,
                    spec.inverter_w, seed=pv_seq, try_region=spec.try_region)
    pv_scale = spec.pv_kwh * _J_PER_KWH / (pv.sum() * STEP_S)
    # Integer watts are exact in float32, so the stored series never exceeds the stored P_inv.
    inverter_w = float(math.ceil(spec.inverter_w * pv_scale))
    local = local_time(start.timestamp(), n)
    load = load_w(np.random.default_rng(load_seq), local, size_for_kwh(local, spec.load_kwh))
    load *= spec.load_kwh * _J_PER_KWH / (load.sum() * STEP_S)
    draw = draws_l(start, _DAYS, spec.draw_l_per_day, seed=draw_seq)
    meta = {
        "name": name,
        "source": _SOURCE.format(region=spec.try_region, station=_TRY_STATIONS[spec.try_region]),
        "seed": spec.seed,
        "start": start.isoformat(),
        "days": _DAYS,
        "step_s": STEP_S,
        "inverter_w": inverter_w,
        "pv": {"kwp": round(spec.kwp * pv_scale, 3), "tilt_deg": spec.tilt_deg,
               "azimuth_deg": spec.azimuth_deg, "losses": spec.losses, "try_region": spec.try_region},
        "spec": asdict(spec),
    }
    arrays = {
        "pv_w": (pv * pv_scale).astype(np.float32),
        "load_w": load.astype(np.float32),
        "draw_l": draw.astype(np.float32),
        "inverter_w": np.array(inverter_w),
        "meta_json": np.array(json.dumps(meta, sort_keys=True)),
    }
    return arrays, meta


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """An np.load-able .npz with fixed zip timestamps, so equal arrays give equal bytes."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for key, arr in arrays.items():
            npy = io.BytesIO()
            np.lib.format.write_array(npy, np.asarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            zf.writestr(info, npy.getvalue(), compress_type=zipfile.ZIP_DEFLATED, compresslevel=9)
    return buf.getvalue()


def dataset_path(name: str) -> Path:
    return DATA_DIR / f"{_spec(name).name}.npz"


@lru_cache(maxsize=None)
def _read(name: str) -> tuple[dict[str, np.ndarray], dict]:
    path = dataset_path(name)
    if not path.exists():
        raise ValueError(f"{path}: dataset file missing; run python -m ewh_sim.datasets generate")
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    for key in ("pv_w", "load_w", "draw_l", "inverter_w", "meta_json"):
        if key not in arrays:
            raise ValueError(f"{path}: field {key} missing")
    return arrays, json.loads(arrays["meta_json"].item())


def dataset_meta(name: str) -> dict:
    """Metadata of a shipped dataset: name, source, seed, start, days, inverter_w, PV system."""
    return dict(_read(name)[1])


def load_dataset(name: str, days: int | None = None, seed: int = 0) -> HouseholdData:
    """A shipped dataset, or its first `days` days; seed must be 0 (the default) or its own."""
    arrays, meta = _read(name)
    if seed not in (0, meta["seed"]):
        raise ValueError(f"dataset {name!r} is shipped with seed {meta['seed']}; seed={seed!r} "
                         "cannot change it (edit SPECS and regenerate instead)")
    n = arrays["pv_w"].size
    if days is not None:
        if isinstance(days, bool) or not isinstance(days, int) or days < 1:
            raise ValueError(f"days must be an integer >= 1, got {days!r}")
        if days * 86400 // STEP_S > n:
            raise ValueError(f"days={days} is beyond dataset {name!r}, which has {meta['days']} days")
        n = days * 86400 // STEP_S
    return HouseholdData(
        name=name,
        start_s=datetime.fromisoformat(meta["start"]).timestamp(),
        pv_w=arrays["pv_w"][:n],
        load_w=arrays["load_w"][:n],
        draw_l=arrays["draw_l"][:n],
        step_s=float(meta["step_s"]),
        inverter_w=float(arrays["inverter_w"]),
    )


def clear_sky_pv_w(name: str, days: int | None = None) -> np.ndarray:
    """Cloudless PV (W per step) of a shipped dataset's installation, for the clearsky forecast."""
    from ewh_sim.pv import pv_power_w

    meta = dataset_meta(name)
    pv = meta["pv"]
    return pv_power_w(datetime.fromisoformat(meta["start"]), meta["days"] if days is None else days,
                      pv["kwp"], pv["tilt_deg"], pv["azimuth_deg"], pv["losses"], meta["inverter_w"],
                      clear_sky=True)


def monthly_net_peaks_kw(house: HouseholdData) -> list[tuple[str, float]]:
    """Peak quarter-hour inflexible net load (load - PV, Eq. 5 without the EWH) per local month."""
    stamps = house.start_s + house.step_s * np.arange(len(house))
    months = ((stamps + utc_offsets_s(stamps)) // 86400).astype("datetime64[D]").astype("datetime64[M]")
    net_kw = (house.load_w - house.pv_w) / 1000
    first = np.flatnonzero(np.r_[True, months[1:] != months[:-1]])
    peaks = np.maximum.reduceat(net_kw, first)
    return [(str(months[i]), float(p)) for i, p in zip(first, peaks)]


def summary_row(name: str) -> dict:
    """Measured figures of a dataset next to its Table 1 targets."""
    house = builtin_house(name)
    s = house.summary()
    row = {"name": name, "days": s["days"], "pv_kwh": s["pv_kwh"], "load_kwh": s["load_kwh"],
           "draw_l_per_day": s["draw_l_per_day"], "inverter_w": house.inverter_w,
           "monthly_net_peaks_kw": monthly_net_peaks_kw(house)}
    if name in SPECS:
        spec = SPECS[name]
        row["table1"] = {"draw_l_per_day": spec.draw_l_per_day, "load_kwh": spec.load_kwh,
                         "pv_kwh": spec.pv_kwh}
    return row


def _format_summary(row: dict) -> str:
    generated = "" if row["name"] in SPECS else " (generated: one fixed year per seed; seed 0)"
    lines = [f"{row['name']}: {row['days']:.0f} days, PV {row['pv_kwh']:.2f} kWh, "
             f"load {row['load_kwh']:.2f} kWh, DHW {row['draw_l_per_day']:.2f} l/day, "
             f"P_inv {row['inverter_w']:.0f} W{generated}"]
    if "table1" in row:
        t = row["table1"]
        label = "held-out target" if row["name"] in HELDOUT_HOUSES else "Table 1"
        lines.append(f"  {label}: PV {t['pv_kwh']:.2f} kWh, load {t['load_kwh']:.2f} kWh, "
                     f"DHW {t['draw_l_per_day']:.2f} l/day")
    lines.append("  monthly peak of load - PV [kW]: "
                 + ", ".join(f"{m} {p:.2f}" for m, p in row["monthly_net_peaks_kw"]))
    return "\n".join(lines)


def plot_week(name: str, out: Path, first_day: int = 0) -> None:
    """PNG of one week of PV, load and hot-water draws of a dataset, on the local clock."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    house = builtin_house(name)
    per_day = round(86400 / house.step_s)
    if not 0 <= first_day <= len(house) // per_day - 7:
        raise ValueError(f"first_day={first_day} leaves no full week in {name!r}")
    week = house.window(first_day * per_day, 7 * per_day)
    stamps = week.start_s + week.step_s * np.arange(len(week))
    local = (stamps + utc_offsets_s(stamps)).astype("datetime64[s]")
    fig, (ax_p, ax_d) = plt.subplots(2, 1, figsize=(9, 4.8), sharex=True,
                                     gridspec_kw={"height_ratios": [2, 1]})
    ax_p.plot(local, week.pv_w / 1000, color="tab:orange", lw=0.9, label="PV")
    ax_p.plot(local, week.load_w / 1000, color="tab:blue", lw=0.9, label="inflexible load")
    ax_p.set_ylabel("kW (15-min mean)")
    ax_p.legend(loc="upper right", fontsize=8)
    ax_p.set_title(f"{name}: one week from day {first_day} (local time)", fontsize=10)
    ax_d.bar(local, week.draw_l, width=np.timedelta64(15, "m"), align="edge", color="tab:cyan")
    ax_d.set_ylabel("hot water L / 15 min")
    fig.autofmt_xdate()
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ewh_sim.datasets", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    gen = sub.add_parser("generate", help="regenerate the shipped files (bit-identical)")
    gen.add_argument("names", nargs="*", default=list(SPECS))
    gen.add_argument("--check", action="store_true", help="compare with the shipped files, write nothing")
    sub.add_parser("list", help="names of the built-in houses")
    summ = sub.add_parser("summary", help="annual totals and monthly net peaks")
    summ.add_argument("names", nargs="*", default=list(BUILTIN_HOUSES),
                      help="built-in houses (default: all, the generated default house first)")
    plot = sub.add_parser("plot", help="PNG of one week of a house")
    plot.add_argument("name")
    plot.add_argument("--out", type=Path, required=True)
    plot.add_argument("--first-day", type=int, default=0)
    args = parser.parse_args(argv)

    if args.command == "generate":
        differ = []
        for name in args.names:
            data = npz_bytes(generate(name)[0])
            path = dataset_path(name)
            if args.check:
                same = path.exists() and path.read_bytes() == data
                print(f"{path.name}: {'identical' if same else 'DIFFERS'}")
                differ += [] if same else [name]
            else:
                DATA_DIR.mkdir(exist_ok=True)
                path.write_bytes(data)
                print(f"wrote {path} ({len(data) / 1024:.0f} kB)")
        return 1 if differ else 0
    if args.command == "list":
        for name in BUILTIN_HOUSES:
            where = (f"shipped, starts {SPECS[name].start}" if name in SPECS
                     else "generated on the fly: one fixed year per seed, starts 2021-10-01")
            print(f"{name}: {where}")
        return 0
    if args.command == "summary":
        for name in args.names:
            try:
                print(_format_summary(summary_row(name)))
            except ValueError as err:
                print(f"error: {err}", file=sys.stderr)
                return 2
        return 0
    plot_week(args.name, args.out, args.first_day)
    print(f"wrote {args.out}")
    return 0

# --- Built-in households by name ------------------------------------------------------------

def _shipped_house(name: str, days: int | None = None, seed: int = 0) -> HouseholdData:
    return load_dataset(name, days=days, seed=seed)


SHIPPED_HOUSES = ("training", "house1", "house2", "house3", "house4", "house5")
HELDOUT_HOUSES = ("heldout1", "heldout2", "heldout3")

BUILTIN_HOUSES: dict[str, Callable[..., HouseholdData]] = {
    "default": default_house,
    **{name: partial(_shipped_house, name) for name in SHIPPED_HOUSES + HELDOUT_HOUSES},
}


def builtin_house(name: str, days: int | None = None, seed: int = 0, **kwargs) -> HouseholdData:
    """A built-in household by name; days=None gives all its data (365 days for ``default``).

    Shipped datasets are fixed: ``days`` cuts their first days (ValueError beyond the data) and
    a seed other than 0 or the dataset's own raises ValueError.
    """
    try:
        factory = BUILTIN_HOUSES[name]
    except KeyError:
        raise ValueError(
            f"unknown household {name!r}; known: {', '.join(sorted(BUILTIN_HOUSES))}"
        ) from None
    if days is not None:
        kwargs["days"] = days
    return factory(seed=seed, **kwargs)


if __name__ == "__main__":
    sys.exit(main())
