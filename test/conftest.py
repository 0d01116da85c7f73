"""Shared fixtures: every ROS test on a domain of its own, localhost only; a small tmpfs for disk-full tests.

The tests' domains and their one helper are in graphkit (:func:`graphkit.held_test_domain`, the run
script's lock files): a test holds its domain for as long as it runs, so no other test, pytest
worker, checkout or run script on this machine joins its graph.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import graphkit as gk
import pytest


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """A ROS domain ID held for this test, set in the environment with localhost discovery."""
    with gk.held_test_domain() as dom:
        monkeypatch.setenv('ROS_DOMAIN_ID', str(dom))
        monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        yield dom


@pytest.fixture
def ros_env(ros_domain: int) -> dict[str, str]:
    """The environment of a ROS test's processes (:func:`ros_domain` set in it, output unbuffered)."""
    return dict(os.environ, PYTHONUNBUFFERED='1')


@pytest.fixture(scope='module')
def module_ros_env() -> Iterator[dict[str, str]]:
    """:func:`ros_env` for a module's fixtures (a run shared by its tests): a domain held for the module."""
    with gk.held_test_domain() as dom:
        yield gk.domain_environ(dom)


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
