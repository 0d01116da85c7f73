"""Parameter files of many shapes under 1 MB: how long ``rrsa simulate --params FILE`` takes to accept or refuse
each, and how much it writes to stderr (the target: under 2 s and under 1 KB, whatever the shape).

Two figures per file: the whole command (a subprocess: interpreter and imports included, the figure a user
sees; the baseline line gives ``rrsa simulate --help``, the same start-up without a file) and the loading
and validating alone, in-process (``load_params_file`` + the scenario's configuration).

Usage: .venv/bin/python scripts/bench_config.py   (one line per file; exit 1 if any misses the target)
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from rrsa_hil.config.scenario import ScenarioError, load, load_params_file
from rrsa_msgs_py.textfiles import MAX_YAML_BYTES

ROOT = Path(__file__).resolve().parents[1]
RRSA = str(ROOT / '.venv' / 'bin' / 'rrsa')
TARGET_S, TARGET_STDERR = 2.0, 1024
MB = 1_000_000


def _bomb(width: int, depth: int) -> str:
    lines = [f'    l0: &l0 [{", ".join(["lol"] * width)}]']
    lines += [f'    l{i}: &l{i} [{", ".join([f"*l{i - 1}"] * width)}]' for i in range(1, depth + 1)]
    return 'bench_plant:\n  damping:\n' + '\n'.join(lines) + '\n'


def _sized(n: int) -> dict[str, Callable[[], str]]:
    return {
        f'one scalar ({n} B)': lambda: 'bench_plant:\n  damping: ' + 'x' * (n - 24) + '\n',
        f'flow list ({n} B)': lambda: 'bench_plant:\n  damping: [' + '1, ' * ((n - 24) // 3) + ']\n',
        f'many keys ({n} B)': lambda: ''.join(f'k{i:07d}: 1\n' for i in range(n // 12)),
        f'nested flow ({n} B)': lambda: '[' * (n // 2) + ']' * (n // 2),
        f'nested block ({n} B)': lambda: ''.join(' ' * min(i, 200) + '- a\n' for i in range(n // 205)),
        f'comment ({n} B)': lambda: '#' * n,
        f'block scalar ({n} B)': lambda: 'bench_plant:\n  damping: |\n' + '    x\n' * ((n - 30) // 6),
    }


SHAPES: dict[str, Callable[[], str]] = {
    'alias bomb 9x9 in damping': lambda: _bomb(9, 9),
    'alias bomb 40x12 in damping': lambda: _bomb(40, 12),
    'valid file (damping 1500)': lambda: 'bench_plant:\n  ros__parameters:\n    damping: 1500.0\n',
    **_sized(MAX_YAML_BYTES - 64),
    **_sized(MB - 1000),
}


def main() -> int:
    bad = 0
    t0 = time.perf_counter()
    subprocess.run([RRSA, 'simulate', '--help'], capture_output=True, timeout=120, check=False)
    print(f'baseline: rrsa simulate --help (interpreter and imports, no file) {time.perf_counter() - t0:5.2f} s')
    with tempfile.TemporaryDirectory() as tmp:
        for name, make in SHAPES.items():
            path = Path(tmp) / 'params.yaml'
            path.write_text(make())
            t0 = time.perf_counter()
            try:
                load('iso_b_70', load_params_file(path))
                inproc = 'accepted'
            except ScenarioError:
                inproc = 'refused'
            load_ms = 1e3 * (time.perf_counter() - t0)
            cmd = [RRSA, 'simulate', '--scenario', 'iso_b_70', '--duration', '0.01', '--quiet', '--params', str(path)]
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
            wall = time.perf_counter() - t0
            err = len(proc.stderr.encode())
            ok = wall < TARGET_S and err < TARGET_STDERR and proc.returncode in (0, 2)
            bad += not ok
            print(
                f'{"ok  " if ok else "MISS"} {name:34s} {path.stat().st_size:8d} B  exit {proc.returncode}  '
                f'stderr {err:4d} B  command {wall:5.2f} s  load+validate {load_ms:7.1f} ms ({inproc})'
            )
    return 1 if bad else 0


if __name__ == '__main__':
    sys.exit(main())
