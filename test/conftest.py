"""Shared fixtures: every ROS test on a domain of its own, localhost only.

The one domain helper of the tests is :func:`rrsa_hil.graph.domain.held_domain` (the run
script's lock files): a test holds its domain for as long as it runs, so no other test, pytest
worker, checkout or run script on this machine joins its graph.
"""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

from rrsa_hil.graph.domain import held_domain

#: Domains of the function-scoped ROS tests (the run script picks from 100..199; Fast DDS's
#: default ports end at 232).
TEST_DOMAINS = range(200, 233)


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """A ROS domain ID held for this test, set in the environment with localhost discovery."""
    with held_domain(TEST_DOMAINS, wait=300.0) as dom:
        monkeypatch.setenv('ROS_DOMAIN_ID', str(dom))
        monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        yield dom


@pytest.fixture
def ros_env(ros_domain: int) -> dict[str, str]:
    """The environment of a ROS test's processes (:func:`ros_domain` set in it)."""
    return dict(os.environ)
