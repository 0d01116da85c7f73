"""Speed figures of the engine and the graph, printed as one JSON object (no pass/fail).

hil_realtime_factor: simulated s per wall s of a 30 s HIL run (iso_b_70) in the engine.
skyhook_grid_seconds: wall time of the 81-point sky-hook grid of 30 s vehicle runs, batched.
graph_steps_per_second, graph_realtime_factor: the node graph in 4 kHz lockstep over a 10 s
HIL scenario (separate processes, recorder included), measured by the recorder;
graph_composed_realtime_factor: the same with every node in one process (--compose all), and the
other modes and executors (see rrsa_hil.tools.graph_bench.graph_figures);
paced_late_fraction, paced_step_p99_us: a 30 s run at --rate 1.0 in the fastest mode.
graph_live_overhead: 1 - steps/s of the same run with --live and one Foxglove client subscribed to
every channel over steps/s without (0.05: 5 % slower; target within 0.10).
rclpy_roundtrip_us: median rclpy round trip between two processes (the floor per hop pair).
composed_to_engine_ratio: graph_composed_realtime_factor / hil_realtime_factor of the same bench run
(target >= 0.1).
paced_*: ``--rate 1.0 --compose all`` over ``--paced-duration`` s (default 60) of HIL iso_b_70, recorder
with zstd, a subscriber in another process on /rrsa/measured (paced_tool_messages), the bare sleep loop's
floor (paced_floor_late_fraction), a lateness histogram (text; PNG under ``--out``, default runs/bench).
reference_hil_realtime_factor (with ``--reference-src DIR``, a second checkout, e.g. of the engine before
it was compiled): that checkout's engine on the same run in a child process of this bench run, and
hil_speedup_vs_reference, the ratio of the two.
``--no-graph`` skips the graph figures; ``--quick`` runs only the composed full-speed run and the paced
run of the graph; ``--profile`` adds the profile table of each mode (CPU per step by node and kind, JSON
key ``profile``, and as Markdown on stderr). ``--help`` lists the options; an unknown one is refused
(exit 2, naming it). Ctrl-C ends the bench with one line and exit 130; its helper processes (graph runs,
the outside reader, the round-trip peers) end with it however it ends, SIGKILL included.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

SKYHOOK_C = (100, 200, 500, 1000, 1200, 1500, 2000, 2500, 3000)
SKYHOOK_CS = (1000, 2000, 3000, 5000, 10000, 20000, 30000, 40000, 50000)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The bench's options (argparse: ``--help`` prints them, an unknown one exits 2 naming it)."""
    ap = argparse.ArgumentParser(
        prog='scripts/bench.sh',
        description='Speed figures of the engine and the graph, printed as one JSON object on stdout (no pass/fail).',
    )
    ap.add_argument('--no-graph', action='store_true', help='engine figures only (no graph runs)')
    ap.add_argument('--quick', action='store_true', help='of the graph, only the composed full-speed run and the paced run')
    ap.add_argument(
        '--paced-duration',
        type=_positive,
        default=60.0,
        metavar='S',
        help='length of the paced run (--rate 1.0 --compose all), s (default 60)',
    )
    ap.add_argument('--out', type=Path, default=Path('runs/bench'), metavar='DIR', help='folder of the PNG (default runs/bench)')
    ap.add_argument('--profile', action='store_true', help='add the profile table of each mode (CPU per step by node and kind)')
    ap.add_argument(
        '--reference-src',
        metavar='DIR',
        default=None,
        help='a second checkout whose engine runs the same HIL run in a child process (default: none)',
    )
    return ap.parse_args(argv)


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float('nan')
    if not 0.0 < value <= 86400.0:
        msg = f'a number of seconds in (0, 86400], got {text!r}'
        raise argparse.ArgumentTypeError(msg)
    return value


def _interrupt_once(signum: int, frame: FrameType | None) -> None:
    """The first Ctrl-C interrupts; later ones are ignored, so that they cannot cut the graph run's stop short."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:  # a background job's ignored SIGINT stays so
        signal.signal(signal.SIGINT, _interrupt_once)
    try:
        return _bench(args)
    except KeyboardInterrupt:
        # The graph runs stopped their nodes on the way out (GraphRun's exit); the helpers die with us.
        sys.stderr.write('bench: interrupted\n')
        return 130


#: The engine figure's run, as a program for this or another checkout's Python path: one short run first
#: (loads the compiled kernels from their cache, imports what the run imports), then the timed 30 s run.
HIL_RTF_PROGRAM = """
from rrsa_hil.config.scenario import load
from rrsa_hil.sim.engine import realtime_factor, run
run(load('iso_b_70', {'duration': 0.1}))
print(realtime_factor(run(load('iso_b_70', {'duration': 30.0}))))
"""


def hil_rtf(src: str | None = None) -> float:
    """hil_realtime_factor of this checkout (``src`` None, in this process) or of the checkout at ``src``
    (its src/ packages first on the Python path of a child process of this Python)."""
    if src is None:
        scope: dict[str, object] = {}
        code = HIL_RTF_PROGRAM.replace('print(', 'rtf = (')
        exec(code, scope)  # noqa: S102 - the constant program above
        return float(scope['rtf'])  # type: ignore[arg-type]
    root = Path(src).resolve() / 'src'
    pkgs = sorted(str(d) for d in root.iterdir() if (d / d.name / '__init__.py').is_file()) if root.is_dir() else []
    if not pkgs:
        msg = f'--reference-src {src}: no packages under {root}'
        raise SystemExit(msg)
    env = {**os.environ, 'PYTHONPATH': os.pathsep.join(pkgs)}
    r = subprocess.run(
        [sys.executable, '-c', HIL_RTF_PROGRAM], env=env, cwd=str(root.parent), capture_output=True, text=True, check=False
    )
    if r.returncode != 0:
        msg = f'--reference-src {src}: its engine run failed: {r.stderr.strip().splitlines()[-1:]}'
        raise SystemExit(msg)
    return float(r.stdout.strip().splitlines()[-1])


def _bench(args: argparse.Namespace) -> int:
    # lazy: --help and a refused option answer at once; a Ctrl-C while importing is caught in main()
    import numpy as np

    from rrsa_hil.config.scenario import load  # lazy: as above
    from rrsa_hil.sim.engine import run_vehicle  # lazy: as above
    from rrsa_msgs_py.envvars import ORPHAN_KILL_ENV  # lazy: as above

    # The bench's graph runs write into temporary folders nobody keeps: should the bench be killed,
    # their nodes are killed at once with it (not stopped cleanly, which takes seconds).
    os.environ[ORPHAN_KILL_ENV] = '1'
    out: dict[str, object] = {}
    out['hil_realtime_factor'] = hil_rtf()
    if args.reference_src:
        out['reference_hil_realtime_factor'] = hil_rtf(args.reference_src)
        ratio = float(out['hil_realtime_factor']) / float(out['reference_hil_realtime_factor'])  # type: ignore[arg-type]
        out['hil_speedup_vs_reference'] = round(ratio, 2)
    cc, ss = np.meshgrid(SKYHOOK_C, SKYHOOK_CS, indexing='ij')
    t0 = time.perf_counter()
    run_vehicle(load('vehicle_iso_b_70', {'rrsa_controller.strategy': 'skyhook'}), c=cc.ravel(), c_s=ss.ravel())
    out['skyhook_grid_seconds'] = time.perf_counter() - t0
    if not args.no_graph:
        from rrsa_hil.tools.graph_bench import graph_figures, graph_run, paced_figures, profile_figures

        paced_s = args.paced_duration
        out_dir = args.out
        if args.quick:
            r = graph_run(10.0, compose='all')
            out['graph_composed_steps_per_second'] = round(r['steps_per_second'], 1)
            out['graph_composed_realtime_factor'] = round(r['realtime_factor'], 3)
            out['graph_composed_run_ok'] = r['ok']
        else:
            out.update(graph_figures(paced_duration=0.0))
        rtf = float(out['graph_composed_realtime_factor'])  # type: ignore[arg-type]
        out['composed_to_engine_ratio'] = round(rtf / float(out['hil_realtime_factor']), 4)  # type: ignore[arg-type]
        # The run of record with --rt, then the same without it (paced_nort_*).
        for prefix, rt in (('paced', True), ('paced_nort', False)):
            paced = paced_figures(paced_s, out_dir, rt=rt, prefix=prefix)
            hist = paced.pop(f'{prefix}_lateness_histogram')
            out.update(paced)
            sys.stderr.write(f'\n{prefix} lateness per step (completion after its release):\n{hist}\n')
        if args.profile:
            # The README's profile table: CPU per step by node and kind, per mode (RRSA_PROFILE=1 runs).
            prof = profile_figures()
            out['profile'] = {m: {'steps_per_second': v['steps_per_second'], 'rows': v['rows']} for m, v in prof.items()}
            for mode, v in prof.items():
                head = f'profile, {mode} ({v["steps_per_second"]:.0f} steps/s; us of CPU per step)'
                sys.stderr.write(f'\n{head}:\n{v["markdown"]}\n')
    print(json.dumps(out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
