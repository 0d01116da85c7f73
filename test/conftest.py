"""Shared fixtures: every ROS test on its own domain, localhost only."""

from __future__ import annotations

import os
import random

import pytest


@pytest.fixture
def ros_env(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Environment of one ROS test: a domain of its own (200..232 are ours in tests), LOCALHOST."""
    worker = os.environ.get('PYTEST_XDIST_WORKER', 'gw0')
    dom = 200 + (int(worker[2:] or 0) * 7 + random.randrange(7)) % 32
    monkeypatch.setenv('ROS_DOMAIN_ID', str(dom))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env = dict(os.environ)
    return env
