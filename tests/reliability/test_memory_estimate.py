"""Issue 27: the default's memory estimate is measured, not assumed.

:func:`aligner.resources.estimate_global` counts the arrays the default allocates (frames,
descriptors, float64 unit rows and their quantised copies, the int32 matrix, the line
filter's sums, the search's backward values and choices, numba's runtime once it runs).
Here the default runs in fresh processes at three sizes -- one on the numpy twins, two
compiled -- and its peak RSS growth over the process before the call is within 20 % of the
estimate."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

#: one run: synthetic 64x32 frames described with the default's HOG, aligned by align()
SCRIPT = r"""
import json, resource, sys
import numpy as np

def status(key):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key):
                return int(line.split()[1]) * 1024

m, n, N = map(int, sys.argv[1:4])
from aligner import resources
from aligner.align import align
from aligner.descriptors import get_extractor

rng = np.random.default_rng(0)
field = rng.integers(0, 256, size=(n + m + N, 32, 64), dtype=np.uint8)
test, refs = field[:m].copy(), [field[k:k + n].copy() for k in range(N)]
del field
get_extractor("hog")(test[:2])  # OpenCV loaded before the baseline, as in a command that decodes frames
est = resources.estimate_global(m, [n] * N, (64, 32))
try:  # reset the peak (VmHWM) to the current RSS
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")
    reset = True
except OSError:  # then ru_maxrss, whose earlier peak (the imports) is below the RSS here
    reset = False
base = status("VmRSS")
align(test, refs)
peak = status("VmHWM") if reset else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"growth": peak - base, "estimate": est.total_bytes,
                  "compiled": resources.global_work_bytes(m, [n] * N, 1)[1]}))
"""


def _measure(m: int, n: int, N: int, compiled: bool) -> dict:
    # the path pinned (twins or kernels): in "auto" the switch to compiled kernels follows the
    # twins' measured CPU time, which a loaded machine (CI's two test workers) stretches past
    # the estimate's prediction, and numba's runtime (165 MiB) then joins a twin-sized run
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "PLACEMATCH_JIT": "always" if compiled else "never"}
    p = subprocess.run([sys.executable, "-c", SCRIPT, str(m), str(n), str(N)], capture_output=True, text=True,
                       env=env, cwd=ROOT, timeout=300)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="peak RSS from /proc (Linux)")
@pytest.mark.parametrize("m, n, N, compiled", [
    (700, 700, 1, False),     # 0.5 M cells: the numpy twins (below numba's start-up)
    (1000, 3000, 1, True),    # 3 M cells, compiled
    (1500, 1500, 2, True),    # 4.5 M cells, two references side by side
])
def test_estimate_within_20_percent_of_peak_rss(m, n, N, compiled):
    r = _measure(m, n, N, compiled)
    assert r["compiled"] is compiled  # the path the estimate modelled is the one asked for
    ratio = r["estimate"] / r["growth"]
    print(f"{m} x {N} x {n}: peak RSS growth {r['growth'] / 2**20:.1f} MiB, estimate "
          f"{r['estimate'] / 2**20:.1f} MiB, ratio {ratio:.3f}")
    assert 0.8 <= ratio <= 1.2, r


def test_estimate_counts_what_the_code_allocates():
    """The model's parts, against arithmetic on the arrays it names (no run)."""
    from aligner import resources

    # compiled, one reference: the search's 9 B a cell (costs, backward values, choices)
    # beside numba's runtime is the peak once the matrix dominates the unit rows
    m = n = 20_000
    work, compiled = resources.global_work_bytes(m, [n], 64)
    assert compiled
    # (the test's float32 unit rows, the filter's 10 B a cell, numba, one block of float32 products)
    filt = 4 * 64 * m + 10 * m * n + resources.JIT_RUNTIME_BYTES + 4 * 256 * n
    assert work == filt  # the filter (costs, prefix sums, best means) is the peak: 10 > 9 B a cell
    # small enough for the two passes at once: the search keeps the forward values too, 13 B a cell
    small, _ = resources.global_work_bytes(3000, [3000], 64)
    assert small >= 13 * 3000 * 3000 + resources.JIT_RUNTIME_BYTES
    # with a second reference the side-by-side join (8 B a cell of the whole) can be the peak
    work2, _ = resources.global_work_bytes(m, [n, n], 64)
    assert work2 >= 8 * m * 2 * n + resources.JIT_RUNTIME_BYTES
    # a larger descriptor costs its rows, the same at any matrix size
    assert resources.global_work_bytes(10, [10], 4096)[0] > resources.global_work_bytes(10, [10], 64)[0]
