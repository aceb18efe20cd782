"""Test session setup: DDS stays on this machine, and each test run has its own ROS domain.

EWH_TEST_DOMAINS=LO-HI confines the suite's ROS domain ids to LO..HI (inclusive), so two suites
on one machine, each given its own range, never share a domain.
"""

import itertools
import os
from pathlib import Path

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


def domain_range(text: str | None) -> range:
    """The ROS domain ids the suite may use: EWH_TEST_DOMAINS "LO-HI", else 20..229."""
    if not text:
        return range(20, 230)
    try:
        lo, hi = (int(x) for x in text.split("-"))
    except ValueError:
        raise ValueError(f"EWH_TEST_DOMAINS must be LO-HI (e.g. 100-140), got {text!r}") from None
    if not 0 <= lo <= hi <= 232:
        raise ValueError(f"EWH_TEST_DOMAINS {text!r}: ids must satisfy 0 <= LO <= HI <= 232 (Fast DDS)")
    return range(lo, hi + 1)


_DOMAINS = domain_range(os.environ.get("EWH_TEST_DOMAINS"))
_start = os.getpid() % len(_DOMAINS)
_domains = itertools.count(1)
os.environ["ROS_DOMAIN_ID"] = str(_DOMAINS[_start])  # for tests that take no fixture


@pytest.fixture
def ros_domain(monkeypatch):
    """A ROS domain of the suite's range that no other test of this run uses (until it wraps)."""
    domain = _DOMAINS[(_start + next(_domains)) % len(_DOMAINS)]
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    return domain


def _shm_files() -> set[str]:
    return {p.name for p in Path("/dev/shm").glob("*fastrtps*")}


def _shm_in_use() -> set[str]:
    """/dev/shm files another process maps or holds open (a Fast DDS port's `_el` lock file is
    only open and locked, never mapped: deleting it lets a new participant take a live port)."""
    used = set()
    for proc in Path("/proc").glob("[0-9]*"):
        if proc.name == str(os.getpid()):
            continue
        try:
            used |= {line.rsplit("/", 1)[-1].strip() for line in (proc / "maps").read_text().splitlines()
                     if "/dev/shm/" in line}
            for fd in (proc / "fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("/dev/shm/"):
                    used.add(target.rsplit("/", 1)[-1])
        except OSError:
            continue
    return used


@pytest.fixture
def dds_shm_cleanup():
    """Remove the Fast DDS shared-memory files that processes this test SIGKILLed left behind:
    the new ones no other live process maps or holds open (this process does not count: its ROS
    is shut down by then but it still maps segments it shared with the killed process)."""
    before = _shm_files()
    yield
    for name in _shm_files() - before - _shm_in_use():
        Path("/dev/shm", name).unlink(missing_ok=True)
