"""``rrsa param`` finds the graph by itself: ``--run DIR`` reads the run's domain from its folder, and
with neither ``--run`` nor ``ROS_DOMAIN_ID`` the one graph running on this machine is used."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import graphkit as gk
import pytest

from rrsa_hil.cli import param as P
from rrsa_hil.config.scenario import load
from rrsa_hil.graph.run import GraphRun
from rrsa_msgs_py import contract as C


def _marker(out: Path, **fields: object) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    (out / 'run.json').write_text(json.dumps({'rrsa_hil': '0', 'command': [], 'pid': os.getpid(), **fields}))
    return out


def test_a_run_folder_names_its_domain_while_its_launcher_lives(tmp_path: Path) -> None:
    assert P.run_domain(str(_marker(tmp_path / 'run', ros_domain=123))) == 123


@pytest.mark.parametrize(
    ('fields', 'said'),
    [
        (None, 'not a run folder'),
        ({}, 'names no ROS domain'),
        ({'ros_domain': 5, 'pid': 2**22 + 12345}, 'is not running'),
    ],
    ids=['no_marker', 'no_domain', 'launcher_ended'],
)
def test_a_run_folder_that_cannot_give_a_live_domain_is_refused_with_the_reason(
    tmp_path: Path, fields: dict[str, object] | None, said: str
) -> None:
    out = tmp_path / 'run'
    out.mkdir()
    if fields is not None:
        _marker(out, **fields)
    with pytest.raises(P.RunNotFound, match=said):
        P.run_domain(str(out))


def test_without_any_hint_one_running_graph_is_chosen_and_several_are_named(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv('ROS_DOMAIN_ID', raising=False)
    monkeypatch.setattr(P, 'running_graphs', lambda: [('/runs/a', 101)])
    assert P.choose_domain(None) == 'rrsa param: the graph of /runs/a (ROS_DOMAIN_ID=101)'
    assert os.environ['ROS_DOMAIN_ID'] == '101'
    monkeypatch.delenv('ROS_DOMAIN_ID')
    monkeypatch.setattr(P, 'running_graphs', lambda: [('/runs/a', 101), ('/runs/b', 140)])
    with pytest.raises(P.RunNotFound, match=r'2 graphs are running: /runs/a \(ROS_DOMAIN_ID=101\), /runs/b .*--run DIR'):
        P.choose_domain(None)
    monkeypatch.setattr(P, 'running_graphs', list)
    with pytest.raises(P.RunNotFound, match='no running graph found'):
        P.choose_domain(None)
    # A domain in the environment is used as it is: nothing is looked for.
    monkeypatch.setenv('ROS_DOMAIN_ID', '7')
    assert P.choose_domain(None) is None
    assert os.environ['ROS_DOMAIN_ID'] == '7'


@pytest.mark.ros
@pytest.mark.slow
def test_param_get_during_a_run_finds_it_from_its_folder_without_an_exported_domain(tmp_path: Path) -> None:
    """A run that picked its own domain (nothing exported): the run folder and the domain locks find it."""
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    cfg = load('iso_b_70', {'duration': 60.0})
    with GraphRun(cfg, tmp_path / 'run', env=env, quiet=True, compose='all', rate=1.0) as graph:
        gk.wait_step(graph.out, 4000, alive=gk.graph_alive(graph))
        marker = json.loads((graph.out / 'run.json').read_text())
        dom = marker['ros_domain']
        assert dom in range(100, 200)
        assert (str(graph.out.resolve()), dom) in P.running_graphs()
        got = subprocess.run(
            [gk.RRSA, 'param', 'get', f'/{C.NODE_BENCH_PLANT}', 'damping', '--run', str(graph.out), '--timeout', '30'],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        graph.stop()
    assert got.returncode == 0, got.stderr
    assert got.stdout.strip() == 'Double value is: 1000.0'
