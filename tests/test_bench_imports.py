"""Every bench script imports: a helper renamed or moved in the packages breaks the bench that
uses it here, not on the day someone next measures with it (bench/week_milp.py imported a
fixed-tax helper after it had gone)."""

import importlib
from pathlib import Path

import pytest

BENCH = sorted(p.stem for p in (Path(__file__).resolve().parents[1] / "bench").glob("*.py") if p.stem != "__init__")


@pytest.mark.parametrize("name", BENCH)
def test_the_bench_script_imports(name):
    importlib.import_module(f"bench.{name}")   # raises ImportError on a name that has gone
