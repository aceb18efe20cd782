"""Test session setup: DDS stays on this machine, and each test run has its own ROS domain."""

import itertools
import os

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
