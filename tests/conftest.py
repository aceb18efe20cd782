"""Test session setup: DDS stays on this machine, and each test run has its own ROS domain."""

import itertools
import os
from pathlib import Path

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
_BASE_DOMAIN = int(os.environ.get("ROS_DOMAIN_ID", 20 + os.getpid() % 150))
_domains = itertools.count()


@pytest.fixture
def ros_domain(monkeypatch):
    """A ROS domain no other test of this run uses (ids stay within Fast DDS's 0-232)."""
    domain = 20 + (_BASE_DOMAIN - 20 + 37 * next(_domains)) % 210
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    return domain


def _shm_files() -> set[str]:
    return {p.name for p in Path("/dev/shm").glob("*fastrtps*")}


@pytest.fixture
def dds_shm_cleanup():
    """Remove the Fast DDS shared-memory files that processes this test SIGKILLed left behind:
    the new ones no other live process maps (this process does not count: its ROS is shut down
    by then but it still maps segments it shared with the killed process)."""
    before = _shm_files()
    yield
    mapped = set()
    for maps in Path("/proc").glob("[0-9]*/maps"):
        if maps.parent.name == str(os.getpid()):
            continue
        try:
            mapped |= {line.rsplit("/", 1)[-1].strip() for line in maps.read_text().splitlines()
                       if "/dev/shm/" in line}
        except OSError:
            continue
    for name in _shm_files() - before - mapped:
        Path("/dev/shm", name).unlink(missing_ok=True)
