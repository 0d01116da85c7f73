"""Shared fixtures: every ROS test on a domain of its own, localhost only; a small tmpfs for disk-full tests.

The one domain helper of the tests is :func:`rrsa_hil.graph.domain.held_domain` (the run
script's lock files): a test holds its domain for as long as it runs, so no other test, pytest
worker, checkout or run script on this machine joins its graph.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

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


@pytest.fixture
def tmpfs(tmp_path: Path) -> Iterator[Path]:
    """A 20 MB tmpfs mounted for the test, always unmounted after it."""
    mnt = tmp_path / 'tmpfs'
    mnt.mkdir()
    r = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=20m', 'tmpfs', str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f'cannot mount a tmpfs (needs root): {r.stderr.strip() or r.returncode}')
    try:
        yield mnt
    finally:
        if subprocess.run(['umount', str(mnt)], capture_output=True).returncode != 0:
            subprocess.run(['umount', '-l', str(mnt)], capture_output=True)
