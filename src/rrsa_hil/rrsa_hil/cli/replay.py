"""``rrsa replay BAG --out DIR``: replay a recorded run with the bag player and record it again.

The bag player (``bag_player`` node) publishes the bag onto its topics with the bag's own timing
(``--rate``: 1.0 the original's, 0 as fast as possible) and the recorder writes what it receives
into ``DIR/bag``, with the original's parameters: the same messages on every per-step topic, so
the replay's metrics (printed as the last line, as ``rrsa analyze`` does) are the original's.
The two nodes run on a ROS domain of their own (picked and locked as the run script does), with
discovery on this machine; a live subscriber of your own (``ros2 topic echo``, the live view) sees
the replay on that domain, which the first line names.

Why a command and not two ``ros2 run`` lines: the recorder has to be subscribed before the player
starts, both need the same domain and the run's parameters, and both must end together on Ctrl-C.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any

import yaml

from rrsa_hil.errors import HilError
from rrsa_hil.output import check_output_dir

#: Longest a replay may take beyond the bag's own duration at the given rate, s (start-up, draining).
SLACK_S = 120.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('bag', help='bag directory to replay (a run folder: RUN_DIR/bag)')
    p.add_argument('--out', required=True, metavar='DIR', help='new folder for the replay: DIR/bag and DIR/logs')
    p.add_argument(
        '--rate',
        type=float,
        default=0.0,
        metavar='FACTOR',
        help='replay speed, a factor of bag time: 1.0 the original timing, 0 as fast as possible (default 0)',
    )


def _run_parameters(bag: Path) -> tuple[Path, str, float]:
    """The bag's rrsa_params.yaml and the recorder's mode and duration from it."""
    params = bag / 'rrsa_params.yaml'
    if not params.is_file():
        msg = f'{bag}: no rrsa_params.yaml (a bag the run script recorded has it): cannot tell its mode and duration'
        raise HilError(msg)
    try:
        data = yaml.safe_load(params.read_text(encoding='utf-8'))
        rec = data['recorder']['ros__parameters']
        return params, str(rec.get('mode', 'hil')), float(rec['duration'])
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        msg = f'{params}: no recorder mode and duration in it ({type(exc).__name__})'
        raise HilError(msg) from None


def _executable(name: str) -> list[str]:
    # lazy: the launcher's plan module knows where colcon installed the executables.
    from rrsa_hil.graph.plan import ROOT

    exe = ROOT / 'install' / 'rrsa_hil' / 'lib' / 'rrsa_hil' / name
    if not exe.exists():
        msg = f'{exe} not found: run scripts/setup.sh (colcon build) first'
        raise HilError(msg)
    return [str(exe)]


def _start(cmd: list[str], env: dict[str, str], log: IO[bytes]) -> subprocess.Popen[bytes]:
    # Each in a session of its own: a Ctrl-C reaches this process, which then stops both in order.
    return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def cmd_replay(args: argparse.Namespace) -> int:
    # lazy: the checks and the domain lock load the bag and launcher modules only when replaying.
    from rrsa_hil.cli.analyze import check_bag
    from rrsa_hil.graph.domain import domain_env, held_domain  # lazy: as above
    from rrsa_hil.graph.processes import stop_processes  # lazy: as above

    bag = Path(args.bag)
    if not bag.is_dir():
        msg = f'{bag}: not found (give a bag folder: RUN_DIR/bag)'
        raise HilError(msg)
    if not args.rate >= 0.0:
        msg = f'--rate must be 0 (as fast as possible) or a positive factor of real time, got {args.rate}'
        raise HilError(msg)
    check_bag(bag)
    params, mode, duration = _run_parameters(bag)
    out = Path(args.out)
    check_output_dir(str(out), '--out')
    if (out / 'bag').exists():
        msg = f'--out {out}: it holds a bag already; give a new folder'
        raise HilError(msg)
    logs = out / 'logs'
    logs.mkdir(parents=True, exist_ok=True)
    recorder_file = logs / 'recorder_params.yaml'
    recorder: dict[str, Any] = {
        'mode': mode,
        'duration': duration,
        'bag': str(out / 'bag'),
        'run_params': str(params),
        'stall_timeout': 20.0,
    }
    recorder_file.write_text(yaml.safe_dump({'recorder': {'ros__parameters': recorder}}))
    player_file = logs / 'bag_player_params.yaml'
    player = {'bag': str(bag), 'rate': float(args.rate), 'wait_for_subscribers': 1}
    player_file.write_text(yaml.safe_dump({'bag_player': {'ros__parameters': player}}))
    procs: list[subprocess.Popen[bytes]] = []
    with held_domain() as dom, open(logs / 'recorder.log', 'wb') as rlog, open(logs / 'bag_player.log', 'wb') as plog:
        env = domain_env(dom)
        sys.stderr.write(f'rrsa replay: {bag} -> {out / "bag"} on ROS_DOMAIN_ID={dom} (rate {args.rate:g})\n')
        try:
            procs.append(_start([*_executable('recorder'), '--ros-args', '--params-file', str(recorder_file)], env, rlog))
            procs.append(_start([*_executable('bag_player'), '--ros-args', '--params-file', str(player_file)], env, plog))
            limit = SLACK_S + (duration / args.rate if args.rate > 0 else duration * 10.0)
            deadline = time.monotonic() + limit
            while procs[0].poll() is None:
                if time.monotonic() > deadline:
                    msg = f'the replay did not finish within {limit:.0f} s: see {logs}'
                    raise HilError(msg)
                if procs[1].poll() not in (None, 0):
                    msg = f'the bag player ended with exit code {procs[1].returncode}: see {logs / "bag_player.log"}'
                    raise HilError(msg)
                time.sleep(0.1)
        finally:
            stop_processes(procs)
    if procs[0].returncode != 0:
        msg = f'the recorder ended with exit code {procs[0].returncode}: see {logs / "recorder.log"}'
        raise HilError(msg)
    # lazy: the analysis of the new bag, as rrsa analyze does it.
    from rrsa_hil.analysis.run import load
    from rrsa_hil.output import emit  # lazy: as above

    a = load(out / 'bag')
    sys.stderr.write(f'rrsa replay: {a.steps} steps recorded into {out / "bag"}\n')
    emit(a.metrics, '-')
    return 0
