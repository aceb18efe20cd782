"""What solving the bound's hardest blocks again adds: a house's proven bound (house_bound.proven_bound)
with `refine_blocks` of its 2-day MILPs stopped at --bound-time-limit solved again at
--refine-time-limit, largest open gap first; the bound before and after, the gain after each
refined block, and the gap against a realised optimum from an optimum cache (the experiment's:
runs/experiment-full/optimum), whose schedule does not depend on the bound.

Usage: .venv/bin/python bench/bound_refine.py --house house5 [--refine-blocks 24] [--refine-time-limit 30]
       [--bound-time-limit 5] [--cache runs/experiment-full/optimum]
(prints one block of lines per house; asserts nothing)
"""

import argparse
import json
import sys
import time
from itertools import accumulate
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ewh_control.planning.house_bound import proven_bound  # noqa: E402
from ewh_sim.importer import load_house  # noqa: E402


def realised_eur(cache: Path, house: str) -> float | None:
    """The newest cached realised optimum of this house [EUR], or None."""
    found = sorted(cache.glob(f"{house}-*.json"), key=lambda p: p.stat().st_mtime)
    return json.loads(found[-1].read_text())["realised_bill_eur"] if found else None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--house", nargs="+", required=True)
    parser.add_argument("--refine-blocks", type=int, default=24)
    parser.add_argument("--refine-time-limit", type=float, default=30.0)
    parser.add_argument("--bound-time-limit", type=float, default=5.0)
    parser.add_argument("--cache", type=Path, default=ROOT / "runs" / "experiment-full" / "optimum")
    args = parser.parse_args()
    for name in args.house:
        house = load_house(name, days=365)
        cpu = time.process_time()
        bound, d = proven_bound(house, time_limit_s=args.bound_time_limit, refine_blocks=args.refine_blocks,
                                refine_time_limit_s=args.refine_time_limit)
        cpu = time.process_time() - cpu
        before = bound - d["refine_gain_eur"]
        real = realised_eur(args.cache, name)
        gaps = "" if real is None else (f"; against the cached realised {real:.2f} EUR: gap "
                                        f"{100 * (real - before) / real:.3f} % -> {100 * (real - bound) / real:.3f} %")
        print(f"{name}: bound {before:.2f} -> {bound:.2f} EUR (+{d['refine_gain_eur']:.2f}: {d['refined_blocks']} of "
              f"{d['day_milps_time_limit']} blocks stopped at {args.bound_time_limit:g} s solved again at "
              f"{args.refine_time_limit:g} s), LP {d['lp_eur']:.2f}, {cpu:.0f} s CPU{gaps}")
        cumulative = " ".join(f"{g:.2f}" for g in accumulate(d["refine_gains_eur"]))
        print(f"  gain after each refined block [EUR]: {cumulative}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
