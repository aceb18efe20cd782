"""The shipped actor behind other comfort floors, greedy, untrained for them: bill, MMP and
cold-draw steps on fleet houses and on the built-in test and held-out houses, against HC in the
same run (issue #24: the shipped learner's comfort on a fleet).

Each variant is the shipped checkpoint with only its floor's parameters changed
(PPOConfig.comfort_floor_*, written to a temporary copy), so the fleet's compiled year
(fleet_sim.simulate) and the agent's own controller (PPOController in the in-process loop) run
it as they run the shipped one. draw_l 0 holds T_min + raise whenever the net load is within the
guard, whether or not the hour drew water before.

Usage: .venv/bin/python bench/floor_variants.py [--fleet-houses 300 | 0] [--houses house1 ...] [--variants NAME ...]
    [--per-house]
(prints two markdown tables; asserts nothing). The adaptive raise's variants (comfort_floor_adapt_*)
and the draw volumes' (comfort_floor_volume_margin_c, _peak_volume_margin_c) run on the built-in
houses only: the compiled fleet year refuses them.
"""

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ewh_control.experiment import fleet_houses as fh  # noqa: E402
from ewh_control.experiment import fleet_sim  # noqa: E402
from ewh_control.learning.checkpoint import with_config  # noqa: E402
from ewh_control.learning.policy import SHIPPED_POLICY  # noqa: E402
from ewh_control.scoring.summary import summarize  # noqa: E402
from ewh_control.simulation.in_process import make_scenario, run_in_process  # noqa: E402
from ewh_sim.datasets import HELDOUT_HOUSES  # noqa: E402

# name -> the floor's fields (PPOConfig.comfort_floor_*) changed from the shipped checkpoint's
# own (SHIPPED_LEVERS: 7 K, 20 L as the mean of 7 days, 1.5 kW guard, peaks 2 h), the first none
DAY_AGO = {"comfort_floor_draw_days": 1}
VARIANTS = {"shipped (7 K, 20 L mean of 7 days, 1.5 kW, peaks 2 h)": {},
            "no floor": {"comfort_floor_raise_c": 0.0, "comfort_floor_peak_hours": 0},
            "7 K, 20 L a day ago, 1.5 kW (no peak trigger)": {**DAY_AGO, "comfort_floor_peak_hours": 0},
            "7 K, 5 L a day ago": {**DAY_AGO, "comfort_floor_peak_hours": 0, "comfort_floor_draw_l": 5.0},
            "7 K, always (0 L)": {**DAY_AGO, "comfort_floor_peak_hours": 0, "comfort_floor_draw_l": 0.0},
            "12 K, always (0 L)": {**DAY_AGO, "comfort_floor_peak_hours": 0, "comfort_floor_draw_l": 0.0,
                                   "comfort_floor_raise_c": 12.0},
            "peaks 2 h, 20 L a day ago": DAY_AGO,
            "peaks 3 h, 20 L a day ago": {**DAY_AGO, "comfort_floor_peak_hours": 3},
            **{f"peaks 2 h, {litres:g} L mean of 7 days": {"comfort_floor_draw_l": litres}
               for litres in (15.0, 10.0, 5.0, 3.0)},
            "peaks 2 h, 10 L mean of 3 days": {"comfort_floor_draw_l": 10.0, "comfort_floor_draw_days": 3},
            **{f"peaks 2 h, {litres:g} L mean of 7 days or a day ago": {"comfort_floor_draw_l": litres,
                                                                       "comfort_floor_day_ago": True}
               for litres in (20.0, 15.0)},
            **{f"peaks 2 h, 20 L mean of 7 days, any of {hours} h ahead": {"comfort_floor_draw_hours": hours}
               for hours in (2, 3, 4)},
            **{f"peaks 2 h, 20 L mean of 7 days, ahead of the backup below T_min + {k:g} K":
               {"comfort_floor_preempt_c": k} for k in (1.0, 2.0, 3.0)},
            # each house its own draw margin (comfort_floor_adapt_*): from 3 K, 0.5 K per cold draw of
            # the agent's, 0.8 x 0.5 K back per cold draw of HC's tank on the same draws
            **{f"adaptive draw raise from 3 K (target {target:g} x HC), peaks at {peak:g} K":
               {"comfort_floor_raise_c": peak, "comfort_floor_adapt_step_c": 0.5,
                "comfort_floor_adapt_start_c": 3.0, "comfort_floor_adapt_target": target}
               for target, peak in ((1.0, 7.0), (0.8, 7.0), (0.8, 6.0), (0.8, 5.0))},
            **{f"fixed {k:g} K": {"comfort_floor_raise_c": k} for k in (3.0, 5.0)},
            # the draw's size (comfort_floor_volume_margin_c): in the shipped floor's hours, heat while
            # the tank could not deliver the hour's largest litres of the last 7 days, last litre >= T_min + margin
            **{f"draw volumes, last litre at T_min + {k:g} K": {"comfort_floor_volume_margin_c": k}
               for k in (0.0, 1.0, 2.0, 3.0)},
            **{f"draw volumes, T_min + {k:g} K, from {litres:g} L": {"comfort_floor_volume_margin_c": k,
                                                                     "comfort_floor_draw_l": litres}
               for k, litres in ((1.0, 10.0), (2.0, 10.0), (1.0, 30.0))},
            **{f"draw volumes, T_min + {k:g} K, any of {hours} h ahead": {"comfort_floor_volume_margin_c": k,
                                                                          "comfort_floor_draw_hours": hours}
               for k, hours in ((1.0, 2), (2.0, 2))},
            **{f"peak volumes, T_b at T_min + {k:g} K": {"comfort_floor_peak_volume_margin_c": k}
               for k in (0.0, 1.0, 2.0)},
            **{f"draw volumes at T_min + {d:g} K, peak volumes at + {k:g} K":
               {"comfort_floor_volume_margin_c": d, "comfort_floor_peak_volume_margin_c": k}
               for d, k in ((0.0, 0.0), (0.0, 1.0), (1.0, 1.0), (2.0, 1.0))}}
MODEL_TANKS = {name for name, changes in VARIANTS.items()  # the compiled fleet year refuses these (fleet_sim)
               if changes.get("comfort_floor_adapt_step_c") or changes.get("comfort_floor_volume_margin_c", -1) >= 0
               or changes.get("comfort_floor_peak_volume_margin_c", -1) >= 0}


def variant_checkpoint(folder: Path, changes: dict) -> str:
    """A copy of the shipped checkpoint in `folder` with the floor's fields `changes`."""
    path = folder / f"{len(list(folder.iterdir()))}.safetensors"
    with_config(SHIPPED_POLICY, path, **changes)
    return str(path)


def fleet_rows(n: int, checkpoints: dict[str, str]) -> list[str]:
    days = 365
    specs = [fh.sample_house(0, i) for i in range(n)]
    inputs = fleet_sim.prepare(lambda r: fh.build_house(0, specs[r], days), specs, days)
    runs = {"HC": fleet_sim.simulate(inputs, "hc")[0]}
    runs |= {name: fleet_sim.simulate(inputs, "shipped", path)[0] for name, path in checkpoints.items()}
    return [f"| {name} | {m['bill_eur'].mean():.2f} | {m['mmp_kw'].mean():.3f} | {m['cold_draws'].mean():.1f} |"
            for name, m in runs.items()]


def house_rows(houses: list[str], checkpoints: dict[str, str], per_house: bool = False) -> list[str]:
    def year(house: str, controller: str, **params) -> tuple[float, float, int]:
        scenario = make_scenario(house=house, controller=controller, controller_params=params)
        r = run_in_process(scenario)
        s = summarize(r.trace, r.meter, scenario.band, scenario.house.step_s)
        return s["bill_eur"]["total_eur"], s["mmp_kw"], s["comfort_violations"]

    runs = {"HC": [year(h, "hc") for h in houses]}
    runs |= {name: [year(h, "ppo", checkpoint=path) for h in houses] for name, path in checkpoints.items()}
    hc = np.array(runs["HC"])
    rows = []
    for name, values in runs.items():
        v = np.array(values)
        worse = int(np.sum(v[:, 2] > hc[:, 2]))
        cells = [f"{b:.2f} / {m:.3f} / {c:.0f}" for b, m, c in v] if per_house else []
        rows.append(" | ".join([f"| {name}", f"{v[:, 0].mean():.2f}", f"{v[:, 1].mean():.3f}", f"{v[:, 2].sum():.0f}",
                                f"{worse}", *cells]) + " |")
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--fleet-houses", type=int, default=300)
    p.add_argument("--houses", nargs="+", default=[f"house{i}" for i in range(1, 6)] + list(HELDOUT_HOUSES))
    p.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS), metavar="NAME",
                   help=f"floors to run beside HC (default all: {', '.join(repr(v) for v in VARIANTS)})")
    p.add_argument("--per-house", action="store_true", help="also each house's bill / MMP / cold-draw steps")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        checkpoints = {name: variant_checkpoint(Path(tmp), VARIANTS[name]) for name in args.variants}
        fleet = {name: path for name, path in checkpoints.items() if name not in MODEL_TANKS}
        if args.fleet_houses and fleet:
            print(f"Fleet houses 0..{args.fleet_houses - 1} (seed 0), one year, means over the houses:\n")
            print("| controller | bill [EUR] | MMP [kW] | cold-draw steps |\n|---|---|---|---|")
            print("\n".join(fleet_rows(args.fleet_houses, fleet)), flush=True)
        print(f"\n{', '.join(args.houses)}, one year each (mean bill and MMP, cold-draw steps summed):\n")
        head = ["controller", "bill [EUR]", "MMP [kW]", "cold-draw steps", "houses colder than HC"]
        head += [f"{h}: bill / MMP / cold" for h in args.houses] if args.per_house else []
        print("| " + " | ".join(head) + " |\n" + "|---" * len(head) + "|")
        print("\n".join(house_rows(args.houses, checkpoints, args.per_house)))


if __name__ == "__main__":
    main()
