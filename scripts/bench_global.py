#!/usr/bin/env python
"""Benchmark of the default (``formulation="global"``): the whole-matrix search, side by side.

Targets (issue 24, this 2-core machine): a 3,600 x 3,600 pair through the default in < 1 s
and < 300 MB; 10,000 x 10,000 in < 10 s. Each row runs in a fresh process (its peak RSS is
its own: ``VmHWM``, reset just before the alignment, so the peak is the alignment's
on top of what the process held: numpy, numba, the inputs), on the same synthetic place field (1,152-D descriptors, the size of
``hog`` at 64x32), compiled kernels loaded before the clock starts. Beside the default: the
previous default (the velocity chain) at the same size, and the default's steps.

    python scripts/bench_global.py            # 3,600 and 10,000
    python scripts/bench_global.py --sizes 1000,3600
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r'''
import json, sys, time
import numpy as np
from scipy.ndimage import gaussian_filter1d
sys.path.insert(0, {root!r})
from aligner import jit
jit.set_mode("always")


def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024  # kB -> MB


m, method = {m}, {method!r}
D = 1152
rng = np.random.default_rng(0)
# the place field in float32, a block of dimensions at a time: the inputs are what the
# process holds before the alignment, not the generator's float64 temporaries
place = np.empty((m + 100, D), np.float32)
for c in range(0, D, 128):
    place[:, c:c + 128] = gaussian_filter1d(rng.normal(size=(m + 100, min(128, D - c))), 2.0, axis=0)
truth = np.minimum((np.arange(m) * 0.9).astype(int) + 50, m + 99)
ref = place[:m] + 0.5 * rng.standard_normal(size=(m, D), dtype=np.float32)
test = place[truth] + 0.5 * rng.standard_normal(size=(m, D), dtype=np.float32)
del place
if method == "global":
    from aligner.global_align import align_global as run
else:
    from aligner.velocity_align import align_velocity as run
run(test[:300], [ref[:300]])  # compile / load the kernels outside the clock
before = status("VmRSS")
with open("/proc/self/clear_refs", "w") as f:
    f.write("5")  # reset the peak (VmHWM) to the present RSS: the peak below is the alignment's
t = time.perf_counter()
cpu = time.process_time()
a = run(test, [ref])
wall, cpu = time.perf_counter() - t, time.process_time() - cpu
ok = float((np.abs(a.best_frame - truth) <= 2).mean())
print(json.dumps({{"wall": wall, "cpu": cpu, "peak_mb": status("VmHWM"), "before_mb": before,
                  "inputs_mb": (test.nbytes + ref.nbytes) / 2**20, "accuracy": ok, "seconds": a.info.get("seconds", {{}})}}))
'''


def row(m: int, method: str) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD.format(root=str(ROOT), m=m, method=method)],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="3600,10000")
    args = ap.parse_args()
    print("| m x n | method | wall s | CPU s | peak RSS MB | RSS before MB | alignment's own MB | costs s | search s | within +-2 |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for m in (int(x) for x in args.sizes.split(",")):
        for method in (("global", "velocity") if m <= 3600 else ("global",)):
            r = row(m, method)
            s = r["seconds"]
            print(f"| {m} x {m} | {'default (global)' if method == 'global' else 'previous default (velocity)'} | "
                  f"{r['wall']:.2f} | {r['cpu']:.2f} | {r['peak_mb']:.0f} | {r['before_mb']:.0f} | {r['peak_mb'] - r['before_mb']:.0f} | {s.get('costs', float('nan')):.2f} | "
                  f"{s.get('search', float('nan')):.2f} | {r['accuracy']:.3f} |", flush=True)


if __name__ == "__main__":
    main()
