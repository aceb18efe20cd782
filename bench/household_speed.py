"""Seconds to generate a year of the synthetic default household (the tests no longer time it).

Usage: .venv/bin/python bench/household_speed.py [--repeat 5]   (prints figures; asserts nothing)
"""

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ewh_sim.household import default_house  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=5)
    args = p.parse_args()
    times = []
    for seed in range(args.repeat):
        t0 = time.perf_counter()
        default_house(seed=seed)
        times.append(time.perf_counter() - t0)
    print(f"default_house, one year (35,040 steps): best {min(times):.3f} s, median "
          f"{sorted(times)[len(times) // 2]:.3f} s of {args.repeat}")


if __name__ == "__main__":
    main()
