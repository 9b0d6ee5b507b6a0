#!/usr/bin/env python
"""Benchmark of decoding a run's frames: a plain OpenCV loop beside ``load_sequence``'s threads.

Issue 27 measured ``load_sequence`` with its 2 threads slower (1.10 s) than a plain loop
(0.58 s) on a 3,576-frame 64x32 run. This prints, in one run and side by side, on the
Nordland summer folder (1,788 PNGs of 64x32) and a Gardens Point folder (200 JPEGs of
960x540), the median of ``--repeats`` of:

- *plain loop*: ``cv2.imread(path, IMREAD_GRAYSCALE)`` and ``cv2.resize`` per file, one thread
  (no checks: the floor of what decoding costs);
- ``load_sequence(threads=1)`` and ``load_sequence()`` (one thread per core, at most 8): the
  checked path every command takes (each file's bytes checked whole, its header's pixel
  count bounded, then decoded), serial and threaded;
- ``placematch describe``'s work (decoding threaded and HOG), for the record.

The stacks are compared byte for byte with the plain loop's: the threads must change nothing.

    python scripts/bench_describe.py [--repeats 5]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SHARED = ROOT.parent / "shared" / "data"
if not SHARED.is_dir():  # a worktree: shared/ sits beside the main checkout
    SHARED = Path(os.environ.get("PLACEMATCH_SHARED", "/work/shared")) / "data"
FOLDERS = {"nordland summer (1,788 x 64x32 PNG)": SHARED / "nordland_trimmed_first_half" / "summer",
           "gardens point day_left (200 x 960x540 JPEG)": SHARED / "gardens_point_walking" / "day_left"}


def plain_loop(paths: list[Path], size: tuple[int, int]) -> np.ndarray:
    import cv2

    out = np.empty((len(paths), size[1], size[0]), np.uint8)
    for i, p in enumerate(paths):
        im = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        out[i] = im if (im.shape[1], im.shape[0]) == size else cv2.resize(im, size, interpolation=cv2.INTER_AREA)
    return out


def timed(fn, repeats: int) -> tuple[float, float, object]:
    """Median wall seconds, median CPU seconds (all threads: what a loaded machine cannot hide), result."""
    times, cpu, result = [], [], None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        result = fn()
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(times), statistics.median(cpu), result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    from aligner.align import DEFAULT_WIDTH, _describe
    from aligner.descriptors import get_extractor
    from aligner.sequences import frame_threads, image_size, list_images, load_sequence, working_size

    threads = frame_threads()
    print(f"{threads} decoding threads (one per core this process may use, at most 8); median of {args.repeats}")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (threads only help on idle ones); "
          "wall seconds, CPU seconds in brackets")
    print(f"{'folder':<44} {'plain loop':>16} {'load 1 thread':>16} {'load ' + str(threads) + ' threads':>16} "
          f"{'threaded/plain':>14} {'+ HOG':>8}")
    for name, folder in FOLDERS.items():
        if not folder.is_dir():
            print(f"{name:<44} missing ({folder})")
            continue
        paths = list_images(folder)
        size = working_size(*image_size(folder), max_width=DEFAULT_WIDTH)
        plain_loop(paths[:20], size)  # OpenCV's import and first-call set-up, outside the times
        t_plain, c_plain, ref = timed(lambda: plain_loop(paths, size), args.repeats)
        t_one, c_one, one = timed(lambda: load_sequence(folder, size=size, threads=1), args.repeats)
        t_many, c_many, many = timed(lambda: load_sequence(folder, size=size), args.repeats)
        if not (np.array_equal(one.images, ref) and np.array_equal(many.images, ref)):
            print(f"{name}: the stacks differ from the plain loop's", file=sys.stderr)
            return 1
        hog = get_extractor("hog")
        t_hog, _, _ = timed(lambda: _describe(many, hog, name), max(1, args.repeats // 2))
        cells = [f"{t:.3f}s ({c:.2f})" for t, c in ((t_plain, c_plain), (t_one, c_one), (t_many, c_many))]
        print(f"{name:<44} {cells[0]:>16} {cells[1]:>16} {cells[2]:>16} {t_many / t_plain:>14.2f} {t_hog:>7.3f}s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
