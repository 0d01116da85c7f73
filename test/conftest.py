"""Shared fixtures: every ROS test on a domain of its own, localhost only; a small tmpfs for disk-full tests.

The tests' domains and their one helper are in graphkit (:func:`graphkit.held_test_domain`, the run
script's lock files): a test holds its domain for as long as it runs, so no other test, pytest
worker, checkout or run script on this machine joins its graph.

Running side by side (pytest-xdist; scripts/test.sh passes ``-n``, see docs/getting-started.md):

* A test module is one xdist group by default (:func:`pytest_collection_modifyitems`): its tests run
  on one worker, one after another, so a module-scoped fixture (one graph run or study shared by
  many tests that only read it) runs once. Nothing to do in a new test file: share a heavy run
  with a ``scope='module'`` fixture and its tests stay together.
* A module whose tests are heavy and share nothing can spread them over the workers: mark the
  tests (or the module's ``pytestmark``) ``pytest.mark.xdist_group('NAME')``; tests with an
  explicit group keep it (one name per independent group).
* Parallel-safe by construction: each test's ROS domain is locked machine-wide (a test waits for
  a free one), tmp_path is per test and per worker, the tmpfs below is mounted in the test's own
  tmp_path, network namespaces carry the test process's pid and a random tag.
* Without ``-n`` (``pytest`` run by hand, ``-p no:xdist``) nothing changes: the groups are unused.
* Tests that measure the wall clock against a bound (a stop within 1 s of a signal, a node found
  within ros2cli's 0.5 s, a paced loop's deadlines, a UDP link's periods) are marked ``serial``
  (:data:`SERIAL_MODULES`): scripts/test.sh runs them after the rest, one at a time, on an
  otherwise idle machine, so that a neighbour's work is not what they measure.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import graphkit as gk
import pytest
from _pytest.nodeid import NodeId

#: Test modules whose tests hold the wall clock to a bound: run alone (marker ``serial``).
SERIAL_MODULES = frozenset(
    {
        'test/hil/graph/test_interrupts.py',
        'test/hil/graph/test_tools_discovery.py',
        'test/hil/graph/test_pacing.py',
        'test/hil/graph/test_intra_process.py',
        'test/hil/graph/test_faults.py',
        'test/hil/graph/test_bench_graph.py',
        'test/hil/nodes/test_bench_io.py',
        'test/hil/nodes/test_bag_player.py',
        # raises KeyboardInterrupt from a SIGALRM handler inside the test's own process (an xdist worker dies of it)
        'test/hil/nodes/test_live_view_stop.py',
        'test/hil/studies/test_study_interrupt.py',
    }
)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Every test without an ``xdist_group`` mark joins its module's group (one worker per module,
    so module-scoped fixtures run once under ``--dist loadgroup``). Before xdist's own hook, which
    turns the marks into the groups it schedules by."""
    for item in items:
        if item.nodeid.split('::', 1)[0].split('@', 1)[0] in SERIAL_MODULES:
            item.add_marker(pytest.mark.serial)
        if item.get_closest_marker('xdist_group') is None:
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split('::', 1)[0]))
    if getattr(config.option, 'loadgroup', False):
        # A worker under --dist loadgroup: the scheduler groups by a nodeid's "@GROUP" suffix. xdist
        # 3.8 adds it by setting item._nodeid, which pytest 9 no longer reads (a node's id is
        # item._id): done here, on the id pytest reports, as xdist means to.
        for item in items:
            if '@' not in item.nodeid and hasattr(item, '_id'):
                item._id = NodeId.parse(f'{item.nodeid}@{_group(item)}')
    if hasattr(config, 'workerinput'):
        # A worker (every worker sorts alike, as xdist requires): the groups with slow tests first,
        # then those with ROS tests, so that the longest groups start first and none is left to run
        # alone at the end; collection order otherwise (stable sort: a module stays contiguous).
        weight: dict[str, int] = {}
        for item in items:
            group = _group(item)
            w = 2 if item.get_closest_marker('slow') else 1 if item.get_closest_marker('ros') else 0
            weight[group] = max(weight.get(group, 0), w)
        first = {g: i for i, g in enumerate(dict.fromkeys(_group(item) for item in items))}
        items.sort(key=lambda item: (-weight[_group(item)], first[_group(item)]))


def _group(item: pytest.Item) -> str:
    mark = item.get_closest_marker('xdist_group')
    assert mark is not None
    return str(mark.args[0] if mark.args else mark.kwargs.get('name', 'default'))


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
