"""numba's compile cache under several processes at once (rrsa_msgs_py.jit)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

# A child: steps a block (compiling lti_step, or loading it from the cache), prints its output and
# whether the kernel came from the cache.
CHILD = """
import json
import numpy as np
from rrsa_msgs_py.lti import DiscreteLti, lti_step
blk = DiscreteLti([[0.5, 0.1], [0.0, 0.25]], [[1.0], [2.0]], [[1.0, -1.0]], [[0.5]], 1e-3)
ys = [blk.step([1.0])[0] for _ in range(5)]
hits = sum(lti_step.stats.cache_hits.values())
print(json.dumps({'y': ys, 'hits': hits}))
"""


def _start(cache: Path) -> subprocess.Popen[str]:
    env = {**os.environ, 'NUMBA_CACHE_DIR': str(cache)}
    return subprocess.Popen([sys.executable, '-c', CHILD], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _result(p: subprocess.Popen[str]) -> dict[str, object]:
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


def test_two_processes_compiling_into_one_cache_at_once_both_succeed_and_a_third_loads_it(tmp_path: Path) -> None:
    cache = tmp_path / 'numba-cache'
    first, second = _start(cache), _start(cache)
    a, b = _result(first), _result(second)
    third = _result(_start(cache))
    # The same IEEE arithmetic in every process, compiled or loaded.
    assert a['y'] == b['y'] == third['y']
    assert third['hits'] >= 1  # loaded from what the two wrote, not compiled again
    assert any(cache.rglob('*.nbi')) and any(cache.rglob('*.nbc'))


def test_a_block_steps_as_its_matrices_say() -> None:
    import numpy as np

    from rrsa_msgs_py.lti import DiscreteLti

    a, b, c, d = np.array([[0.5, 0.1], [0.0, 0.25]]), np.array([[1.0], [2.0]]), np.array([[1.0, -1.0]]), np.array([[0.5]])
    blk = DiscreteLti(a, b, c, d, 1e-3)
    x = np.zeros(2)
    for _ in range(5):
        y = blk.step([1.0])[0]
        want = float(c[0] @ x + d[0, 0])
        x = a @ x + b[:, 0]
        assert abs(y - want) <= 1e-15 * max(1.0, abs(want))
    np.testing.assert_allclose(blk.x, x, rtol=1e-15)
