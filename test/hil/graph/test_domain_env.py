"""ROS_DOMAIN_ID is read as rcl reads it, and what rcl would read as another domain is refused.

rcl takes an empty ``ROS_DOMAIN_ID`` as unset (the launcher then picks a free domain and prints it);
anything that is not a decimal domain ID the launcher and rcl read alike is refused before a node
starts: one line naming ROS_DOMAIN_ID, exit 2, no traceback, nothing written.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from rrsa_hil.graph.domain import MAX_DOMAIN_ID, parse_domain_id
from rrsa_hil.graph.fastdds import PROFILE_VARS
from rrsa_hil.output import UsageError

ROOT = Path(__file__).resolve().parents[3]
PYTHON = str(ROOT / '.venv' / 'bin' / 'python')


def _no_profile() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in PROFILE_VARS}


@pytest.mark.parametrize(
    ('text', 'domain'),
    [(None, None), ('', None), ('0', 0), ('7', 7), ('232', MAX_DOMAIN_ID)],
)
def test_a_domain_id_rcl_reads_alike_is_taken_and_empty_means_unset(text: str | None, domain: int | None) -> None:
    assert parse_domain_id(text, env=_no_profile()) == domain


@pytest.mark.parametrize('text', ['-1', 'abc', '1x', '999', '233', '010', '0x10', '+5', ' 5', '5 ', '1.0'])
def test_a_value_rcl_would_read_as_another_domain_or_fast_dds_cannot_map_is_refused(text: str) -> None:
    with pytest.raises(UsageError, match='ROS_DOMAIN_ID'):
        parse_domain_id(text, env=_no_profile())


def test_a_domain_above_232_is_taken_when_a_fast_dds_profile_maps_its_ports() -> None:
    env = {PROFILE_VARS[0]: '/some/profile.xml'}
    assert parse_domain_id('254', env=env) == 254
    with pytest.raises(UsageError, match='out of range'):
        parse_domain_id('65536', env=env)


@pytest.mark.parametrize('value', ['-1', 'abc', '999'])
def test_the_launcher_refuses_a_bad_ros_domain_id_in_one_line_before_anything_starts(tmp_path: Path, value: str) -> None:
    out = tmp_path / 'run'
    env = dict(_no_profile(), ROS_DOMAIN_ID=value, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    res = subprocess.run(
        [PYTHON, '-P', '-m', 'rrsa_hil.graph.cli', 'iso_b_70', '--duration', '0.2', '--no-plots', '--out', str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2, res.stderr
    assert len(lines) == 1 and lines[0].startswith('run_graph: error: ROS_DOMAIN_ID='), res.stderr
    assert repr(value) in lines[0] or value in lines[0], lines[0]
    assert 'Traceback' not in res.stderr and res.stdout == ''
    assert not out.exists()  # no folder claimed, no logs: no node was started


def test_the_launcher_refuses_a_bad_domain_option_the_same_way(tmp_path: Path) -> None:
    out = tmp_path / 'run'
    res = subprocess.run(
        [PYTHON, '-P', '-m', 'rrsa_hil.graph.cli', '--duration', '0.2', '--domain', '1x', '--out', str(out)],
        env=_no_profile(),
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert res.returncode == 2 and res.stderr.strip().splitlines() == [
        "run_graph: error: --domain='1x' is not a ROS domain ID: give a whole number 0..232 in decimal, "
        'without sign, spaces or leading zeros'
    ], res.stderr
    assert not out.exists()
