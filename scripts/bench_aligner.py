#!/usr/bin/env python
"""Benchmark of the aligner: max-flow solvers side by side, the N = 1 DP, the cost volume, HOG.

Everything is measured in one run on the same inputs, so the ratios are fair. Prints
Markdown tables (paste them as they are). Targets (issue 2, this 2-core machine):

- fast path >= 40x networkx at (N, m, k_max) = (5, 900, 50), and < 0.6 s there from
  cost volume to matches; < 0.05 s at (2, 600, 5);
- N = 1: the DP vs max flow at (1, 1000, 50), both timings;
- cost volume < 0.1 s at (5, 900, 50) with 4,000-long descriptors;
- HOG > 500 frames/s at 320x240.

Then the tuning-free default against today's fixed window (issue 9): at (5, 900) at most
1.5x the fixed k_max = 50 path; a 1 x 3,600 pair under 2 s and 300 MB.

Then what the paper's one-sided smoothing does: paper vs exact graph on Gardens Point
and on the synthetic volumes (columns cut twice, labellings that differ).

Then (issue 16) every measurement against the machine's limit for its size (bandwidth
or sgemm bound, the ratio), the numpy and compiled chain DPs side by side with
PyMaxflow, and the max-flow graph's bytes per node in fresh processes.

    python scripts/bench_aligner.py            # everything (networkx at St Lucia size: ~20 s)
    python scripts/bench_aligner.py --quick    # skip networkx at (5, 900, 50)
    python scripts/bench_aligner.py --limits --compare-ref e9abff4   # the limit tables, that revision side by side
    OPENBLAS_NUM_THREADS=1 python scripts/bench_aligner.py --limits  # one BLAS thread (a shared machine)
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
# The kernels are what this bench times: compiled on every call (the default, auto, runs
# the numpy twins on a small job; scripts/bench_cli.py times commands as users run them)
os.environ.setdefault("PLACEMATCH_JIT", "always")

from aligner.align import align, align_costs  # noqa: E402
from aligner.costs import cost_volume  # noqa: E402
from aligner.descriptors import get_extractor  # noqa: E402
from aligner.dp import chain_dp  # noqa: E402
from aligner.network import build_network  # noqa: E402
from aligner.solvers import solve  # noqa: E402
from aligner.surface import read_surface  # noqa: E402

GARDENS_POINT = ROOT.parent / "shared" / "data" / "gardens_point_walking"
SIZES = [(1, 400, 5), (2, 600, 5), (5, 900, 50)]
SEED = 0
#: this machine class (issue 16): sgemm with threads, streaming reads
SGEMM_FLOPS = 297e9
STREAM_BYTES = 16e9


def synthetic_volume(N: int, m: int, k_max: int, seed: int = SEED, D: int = 256) -> np.ndarray:
    """Eq. (1)'s volume of :func:`synthetic_runs` (see there)."""
    runs = synthetic_runs(N, m, k_max, seed, D)
    return cost_volume(runs[0], runs[1:], k_max)


def synthetic_runs(N: int, m: int, k_max: int, seed: int = SEED, D: int = 256) -> list[np.ndarray]:
    """A cost volume made the way a real one is: N + 1 runs along one route, each with
    its own speed profile (a slow swing, and a ~20-frame stop in every other run),
    descriptors sampled from one smooth non-negative "world" along the route (an AR(1)
    process, HOG-like after a ReLU) times a per-run gain plus per-frame noise, then
    eq. (1) with :func:`aligner.costs.cost_volume`. Costs come out like Gardens Point's
    HOG costs (quartiles ~0.28 / 0.40 / 0.47)."""
    rng = np.random.default_rng(seed)
    places = int(1.5 * m) + 2 * k_max + 10
    x = np.empty((places, D))
    x[0] = rng.standard_normal(D)
    for p in range(1, places):
        x[p] = 0.9 * x[p - 1] + np.sqrt(1 - 0.81) * rng.standard_normal(D)
    world = np.maximum(x, 0)
    runs = []
    for r in range(N + 1):
        t = np.arange(m)
        speed = 1.0 + 0.3 * np.sin(2 * np.pi * t / 200 + rng.uniform(0, 2 * np.pi))
        if r % 2 == 1:
            t0 = rng.integers(0, m - 20)
            speed[t0 : t0 + 20] = 0.0
        s = np.clip(np.concatenate([[0.0], np.cumsum(speed[:-1])]) + k_max, 0, places - 1.001)
        i0 = np.floor(s).astype(int)
        w = (s - i0)[:, None]
        desc = (1 - w) * world[i0] + w * world[i0 + 1]
        runs.append((rng.uniform(0.5, 1.5) * desc + 0.5 * np.maximum(rng.standard_normal((m, D)), 0)).astype(np.float32))
    return runs


def best_of(fn, repeats: int):
    best, out = np.inf, None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def run_solver(C: np.ndarray, solver: str, formulation: str = "paper", eta: float = 0.01) -> dict:
    t0 = time.perf_counter()
    net = build_network(C, eta, formulation)
    t_net = time.perf_counter() - t0
    cut = solve(net, solver)
    t1 = time.perf_counter()
    read_surface(C, cut.source_side)
    t_surf = time.perf_counter() - t1
    return {
        "build": t_net + cut.build_seconds,
        "solve": cut.solve_seconds,
        "surface": t_surf,
        "total": time.perf_counter() - t0,
        "flow": cut.flow_value,
        "solver": cut.solver,
        "double": int((net.cuts_per_column(cut.source_side) > 1).sum()),
    }


def timed_solver(C, solver, repeats, formulation="paper"):
    runs = [run_solver(C, solver, formulation) for _ in range(repeats)]
    return min(runs, key=lambda r: r["total"])


def table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def bench_solvers(quick: bool) -> None:
    print("## Max flow: networkx (reference) vs the fast path, paper graph, eta = 0.01\n")
    print("Times in seconds (fast solvers: best of 3). `fast` = solver=\"auto\" (dp for N = 1, else maxflow).\n")
    rows = []
    for N, m, k in SIZES:
        C = synthetic_volume(N, m, k)
        big = (N, m, k) == (5, 900, 50)
        results = {}
        if not (quick and big):
            results["networkx"] = run_solver(C, "networkx")
        for s in ["auto", "maxflow", "scipy"] + (["dp"] if N == 1 else []):
            if s == "dp":
                continue  # auto is dp for N = 1
            results[s] = timed_solver(C, s, 3)
        ref = results.get("networkx", results["maxflow"])
        for name, r in results.items():
            label = "fast (" + r["solver"] + ")" if name == "auto" else name
            ratio = ""
            if "networkx" in results and name != "networkx":
                ratio = f"{results['networkx']['total'] / r['total']:.0f}x"
            agree = abs(r["flow"] - ref["flow"]) <= 1e-6 * abs(ref["flow"])
            rows.append([f"({N}, {m}, {k})", f"{N * m * (2 * k + 1):,}", label, f"{r['build']:.4f}", f"{r['solve']:.4f}",
                         f"{r['surface']:.4f}", f"{r['total']:.4f}", ratio, f"{r['flow']:.6f}", "yes" if agree else "NO"])
    print(table(["(N, m, k_max)", "nodes", "solver", "build", "solve", "surface", "cost volume -> matches", "vs networkx", "flow value", "same flow"], rows))
    print()


def bench_dp() -> None:
    print("## N = 1: the dynamic program vs max flow at (1, 1000, 50)\n")
    C = synthetic_volume(1, 1000, 50, seed=1)
    rows = []
    for formulation in ["paper", "exact"]:
        net = build_network(C, 0.01, formulation)
        t_dp, sol = best_of(lambda: chain_dp(net.shift[0], net.occ_j[0], formulation), 5)
        per = {}
        for s in ["maxflow", "scipy"]:
            per[s] = timed_solver(C, s, 3, formulation)
        dp_full = timed_solver(C, "dp", 5, formulation)
        for s, r in per.items():
            rows.append([formulation, s, f"{r['total']:.4f}", f"{r['flow']:.6f}", ""])
        rows.append([formulation, "dp (chain_dp alone)", f"{t_dp:.4f}", f"{sol.value:.6f}",
                     f"{min(r['total'] for r in per.values()) / t_dp:.0f}x faster than the best max flow; certified: {sol.certified}"])
        rows.append([formulation, "dp (cost volume -> matches)", f"{dp_full['total']:.4f}", f"{dp_full['flow']:.6f}", dp_full["solver"]])
    print(table(["formulation", "solver", "seconds", "flow / optimum", "note"], rows))
    print()


def bench_cost_volume() -> float:
    rng = np.random.default_rng(2)
    test = rng.random((900, 4000), dtype=np.float32)
    refs = [rng.random((900, 4000), dtype=np.float32) for _ in range(5)]
    t, _ = best_of(lambda: cost_volume(test, refs, 50), 5)
    return t


def bench_hog() -> float:
    rng = np.random.default_rng(3)
    frames = (rng.random((400, 240, 320)) * 255).astype(np.uint8)
    hog = get_extractor("hog")
    hog(frames[:10])
    t, out = best_of(lambda: hog(frames), 3)
    return len(frames) / t, out.shape[1]


def _cost_volume_in_subprocess(env: dict) -> float | None:
    code = f"import sys; sys.path.insert(0, {str(ROOT / 'scripts')!r}); import bench_aligner as b; print(b.bench_cost_volume())"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    return float(out.stdout.split()[-1]) if out.returncode == 0 and out.stdout.strip() else None


def bench_inputs() -> None:
    print("## Cost volume and descriptors\n")
    t = bench_cost_volume()
    rows = [["cost volume (5, 900, 50), D = 4000 float32", f"{t:.4f} s", "< 0.1 s", "yes" if t < 0.1 else "NO"]]
    # BLAS threads spin when another process holds a core, so a 1-thread run is shown
    # too; OPENBLAS_CORETYPE (set on some machines here) slows current numpy: if set,
    # the same measure without it.
    variants = [("  same, OPENBLAS_NUM_THREADS=1", {**os.environ, "OPENBLAS_NUM_THREADS": "1"})]
    blas = [k for k in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE") if k in os.environ]
    if blas:
        variants.append((f"  same, without {', '.join(blas)}", {k: v for k, v in os.environ.items() if k not in blas}))
    for label, env in variants:
        t2 = _cost_volume_in_subprocess(env)
        if t2 is not None:
            rows.append([label, f"{t2:.4f} s", "< 0.1 s", "yes" if t2 < 0.1 else "NO"])
    fps, dims = bench_hog()
    rows.append([f"HOG (OpenCV) 320x240, {dims} dims", f"{fps:.0f} frames/s", "> 500 frames/s", "yes" if fps > 500 else "NO"])
    print(table(["what", "measured", "target", "met"], rows))
    print()


def bench_one_sided() -> None:
    print("## The paper's one-sided smoothing vs the exact graph\n")
    rows = []
    for N, m, k in SIZES:
        C = synthetic_volume(N, m, k)
        p, e = align_costs(C, formulation="paper"), align_costs(C, formulation="exact")
        rows.append([f"synthetic ({N}, {m}, {k})", p.double_cut_columns, f"{(p.shift == e.shift).mean():.3f}",
                     f"{(p.best_frame == e.best_frame).mean():.3f}", f"{p.flow_value:.4f} / {e.flow_value:.4f}", "", ""])
    if (GARDENS_POINT / "day_left").is_dir():
        refs = ["day_right", "night_right"]
        a = align(GARDENS_POINT / "day_left", [GARDENS_POINT / r for r in refs], k_max=5)
        j = np.arange(len(a.best_frame))
        acc = lambda r: ((r.best_frame >= 0) & (np.abs(r.best_frame - j) <= 3)).mean()
        for eta in [0.01, 0.1, 1.0]:
            p = align_costs(a.cost, eta=eta, formulation="paper")
            e = align_costs(a.cost, eta=eta, formulation="exact")
            rows.append([f"Gardens Point day_left vs {' + '.join(refs)}, k_max=5, eta={eta:g}", p.double_cut_columns,
                         f"{(p.shift == e.shift).mean():.3f}", f"{(p.best_frame == e.best_frame).mean():.3f}",
                         f"{p.flow_value:.4f} / {e.flow_value:.4f}", f"{acc(p):.3f}", f"{acc(e):.3f}"])
        for r in refs:
            one = align(GARDENS_POINT / "day_left", [GARDENS_POINT / r], k_max=5)
            sol = chain_dp(*_chain(one.cost), "paper")
            rows.append([f"Gardens Point day_left vs {r} only (N = 1), eta=0.01", one.double_cut_columns, "", "",
                         f"DP certified: {sol.certified}", f"{acc(one):.3f}", ""])
    print(table(["volume", "paper: columns cut twice", "same k* (paper vs exact)", "same best match", "flow paper / exact",
                 "within ±3, paper", "within ±3, exact"], rows))
    print()


def _peak_in_subprocess(code: str) -> dict:
    """Run ``code`` (which prints a JSON dict) in a fresh interpreter; add its peak RSS."""
    import json

    wrapper = (
        "import json, resource, sys, time, tracemalloc; "
        f"sys.path.insert(0, {str(ROOT / 'scripts')!r}); sys.path.insert(0, {str(ROOT)!r}); "
        "import bench_aligner as b; from aligner.align import align; "
        "base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss; "
        f"{code}; "
        "out['peak_rss_mb'] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024; "
        "out['baseline_rss_mb'] = base / 1024; print(json.dumps(out))"
    )
    res = subprocess.run([sys.executable, "-c", wrapper], capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def bench_velocity() -> None:
    print("## The tuning-free default (formulation velocity) vs today's fixed-window path\n")
    print("Descriptors in, matches out (D = 256 synthetic route descriptors, desynchronised runs). "
          "`fixed k_max = 50` = cost volume + the paper graph on PyMaxflow; `default` = `align()` with no "
          "tuning argument (coarse pass over every whole reference, band, eta auto, exact DP per reference). "
          "Peak memory measured in a fresh process: tracemalloc peak of the alignment and the process's max RSS.\n")
    rows = []
    runs = synthetic_runs(5, 900, 50)
    t_fixed, _ = best_of(lambda: align_costs(cost_volume(runs[0], runs[1:], 50), eta=0.01, formulation="paper"), 3)
    t_new, _ = best_of(lambda: align(runs[0], runs[1:]), 3)
    rows.append(["(5, 900)", f"{t_fixed:.3f}", f"{t_new:.3f}", f"{t_new / t_fixed:.2f}", "<= 1.5", "yes" if t_new <= 1.5 * t_fixed else "NO"])
    print(table(["(N, m)", "fixed k_max = 50 (s)", "default (s)", "default / fixed", "target", "met"], rows))
    print()
    # a warm-up call first: the compiled DP kernel is loaded (or compiled) once per process
    code = ("runs = b.synthetic_runs(1, 3600, 60); t = time.perf_counter(); align(runs[0][:50], [runs[1][:50]]); "
            "warm = time.perf_counter() - t; tracemalloc.start(); t = time.perf_counter(); "
            "a = align(runs[0], runs[1:]); t = time.perf_counter() - t; "
            "out = {'seconds': t, 'traced_peak_mb': tracemalloc.get_traced_memory()[1] / 2**20, "
            "'warm_up': warm, 'stride': a.info['coarse_stride_per_reference'][0], 'band': a.k_max}")
    r = _peak_in_subprocess(code)
    print(table(["(N, m)", "alignment (s)", "first call, kernel load (s)", "alignment's peak memory (MB, tracemalloc)",
                 "process peak RSS (MB)", "RSS of the imports (MB)", "coarse stride", "band", "target", "met"],
                [["(1, 3600)", f"{r['seconds']:.3f}", f"{r['warm_up']:.2f}", f"{r['traced_peak_mb']:.0f}", f"{r['peak_rss_mb']:.0f}",
                  f"{r['baseline_rss_mb']:.0f}", r["stride"], f"±{r['band']}", "< 2 s, < 300 MB",
                  "yes" if r["seconds"] < 2 and r["traced_peak_mb"] < 300 else "NO"]]))
    print("\nThe process RSS is mostly the imports (numpy, OpenCV, SciPy, numba); the alignment itself adds the traced peak.\n")
    print()


def _chain(C):
    net = build_network(C, 0.01, "paper")
    return net.shift[0], net.occ_j[0]


def _ratio(t: float, bound: float) -> str:
    return f"{t / bound:.1f}x"


#: One BLAS thread: every measurement in the limit tables is single-threaded, and is timed
#: by the thread's CPU time, so that other processes on a shared machine do not count
#: against it (with BLAS threads, the cost volume and sgemm are timed by the wall clock).
ONE_THREAD = os.environ.get("OPENBLAS_NUM_THREADS") == "1"


def _blas_clock():
    return time.thread_time if ONE_THREAD else time.perf_counter


def measure_limits() -> tuple[float, float]:
    """This machine's sgemm FLOP/s (BLAS threads as set) and streaming-read bytes/s, best of 3."""
    rng = np.random.default_rng(0)
    a = rng.random((2000, 2000), dtype=np.float32)
    b = rng.random((2000, 2000), dtype=np.float32)
    t_mm = side_by_side([lambda: a @ b], 3, _blas_clock())[0]
    x = rng.random(256 * 2**20 // 8)  # 256 MiB, far past the caches
    t_rd = side_by_side([x.sum], 3, time.thread_time)[0]
    return 2 * 2000**3 / t_mm, x.nbytes / t_rd


def _status_kb(field: str) -> int:
    return int([line for line in open("/proc/self/status") if line.startswith(field)][0].split()[1])


def peak_bytes(fn) -> int:
    """Peak RSS growth while ``fn`` runs: freed heap memory handed back first (glibc's
    malloc_trim), so that what ``fn`` allocates must be mapped anew, then the kernel's
    high-water mark reset (Linux; 0 elsewhere)."""
    import ctypes

    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        return 0
    before = _status_kb("VmRSS")
    fn()
    return max(0, _status_kb("VmHWM") - before) * 1024


def side_by_side(fns: list, repeats: int, clock=time.perf_counter) -> list[float]:
    """Best time of each of ``fns`` by ``clock``, run in turns (so a busy spell hits them alike)."""
    best = [np.inf] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t = clock()
            fn()
            best[i] = min(best[i], clock() - t)
    return best


def load_revision(rev: str, tmp: Path) -> tuple[Path, dict]:
    """``rev``'s tree in ``tmp`` and its kernel and cost modules, importable side by side with today's."""
    import importlib

    tar = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tmp)], input=tar, check=True)
    import types

    # the revision's aligner as a package of its own name (its __init__ not run), so that its
    # modules' relative imports (kernels -> jit) find the revision's files, not today's
    for loaded in [k for k in sys.modules if k == "ref_aligner" or k.startswith("ref_aligner.")]:
        del sys.modules[loaded]  # another revision loaded before
    pkg = types.ModuleType("ref_aligner")
    pkg.__path__ = [str(tmp / "aligner")]
    sys.modules["ref_aligner"] = pkg
    mods = {}
    for name in ("kernels", "costs"):
        if not (tmp / "aligner" / f"{name}.py").is_file():
            continue  # older than that module: its tables show today's code only
        mods[name] = importlib.import_module(f"ref_aligner.{name}")
    return tmp, mods


def _ref_cols(t_now: float, t_ref: float | None, bound: float) -> list[str]:
    if t_ref is None:
        return []
    return [f"{t_ref * 1e3:.3f}", _ratio(t_ref, bound), f"{t_ref / t_now:.1f}x"]


def _dp_floors():
    """Three floors of the chain DP, timed beside it: the first two no kernel of its present API can go under, the third none compiled by numba.

    - traffic: one numpy pass that reads ``shift`` and ``occ`` and writes a gaps-sized array.
      The DP must read both inputs (~8 B per node each) and writes one choice per node (2 B;
      the gaps, 8 B, only where the paper's certificate fails): two arrays and more where
      the bound counts one read of the volume;
    - scans: the forward pass's two running minima per column (down, then up, each element
      waiting on the previous element's min) compiled with nothing else: no coordinates, no
      certificate, no backtrack. Column ``j+1``'s down scan needs column ``j``'s up scan
      finished and vice versa, so these ~2 (K-1) dependent steps per column are serial;
    - values: the forward pass as numba compiles it at the least, values only: per column
      the inputs of both scans (``x``, ``x + W`` and ``x - W``, with one fixed row of
      coordinates), the two running minima as separate loops (independent of each other,
      so the core may overlap them), and the combined gaps with the certificate. No
      coordinates per column, no arguments or choices, no backtrack: what the DP does
      besides comes on top of it.

    ``None`` without numba."""
    try:
        from numba import njit
    except ImportError:  # pragma: no cover
        return None

    @njit(cache=True, nogil=True)
    def two_scans(sh, out):  # pragma: no cover - compiled
        m, n = sh.shape
        nu, one = np.uint64(n), np.uint64(1)  # unsigned: no negative-index wraparound per access
        d = np.empty(n)
        for j in range(np.uint64(m - 1)):
            rd = np.inf
            for i in range(nu):
                a = nu - one - i
                rd = min(rd, out[j, a] + sh[j, a])
                d[a] = rd
            ru = np.inf
            for a in range(nu):
                ru = min(ru, out[j, a] + sh[j, a])
                out[j + one, a] = min(ru, d[a])
        return out

    @njit(cache=True, nogil=True)
    def values(sh, w, out):  # pragma: no cover - compiled
        m, n = sh.shape
        g0, g1 = np.zeros(n), np.zeros(n)
        xw, v, up, down = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        ok = True
        for j in range(m - 1):
            for a in range(n):
                x = g0[a] + sh[j, a]
                xw[a] = x + w[a]
                v[a] = x - w[a]
            run = v[0]
            for a in range(n):
                run = v[a] if v[a] < run else run
                up[a] = run
            run = xw[n - 1]
            for i in range(n):
                a = n - 1 - i
                run = xw[a] if xw[a] <= run else run
                down[a] = run
            for a in range(n):
                g = min(up[a] + w[a], down[a] - w[a])
                g1[a] = g
                ok &= g0[a] <= g
            g0, g1 = g1, g0
        out[0, 0] = ok
        return out

    def traffic(sh, oc, out):
        n = sh.shape[1]
        return np.add(sh[1:], oc[:, 1 : n + 1], out=out[1:])

    return traffic, two_scans, values


def bench_dp_limits(stream: float, ref: dict | None, rev: str) -> None:
    from aligner import kernels
    from aligner.dp import _check

    ref = ref if ref and "kernels" in ref else None
    print("## The N = 1 chain DP against the bandwidth bound: numpy twin vs compiled, and PyMaxflow\n")
    print(f"bound = N m (2k+1) 8 B / {stream / 1e9:.1f} GB/s (one read of a float64 volume). Kernel times: "
          "best of 5 by the thread's CPU time, run in turns; the compiled kernel's first call (loading its cache) is warmed up. `uniform "
          "noise`: the paper certificate fails and the relaxation sweeps run. Peak: RSS growth of one "
          f"compiled call (freed heap memory handed back first, so its arrays are mapped anew).{' `' + rev + '`: the same kernel at that revision, same inputs, same run.' if ref else ''} "
          "`traffic floor`: a numpy pass reading shift and occ and writing a gaps-sized array (the DP's two inputs, where the "
          "bound counts one read, and more); `scan floor`: the forward pass's two dependent running "
          "minima per column compiled alone; `values floor`: the whole forward pass as numba compiles it, values only (no "
          "coordinates per column, no arguments, no backtrack; see `_dp_floors`); all three timed in turns with the kernel.\n")
    floors = _dp_floors()
    rows = []
    cases = [("route", (1, 400, 5)), ("route", (1, 1000, 5)), ("route", (1, 10000, 5)), ("route", (1, 1000, 50)),
             ("route", (1, 3600, 60)), ("uniform noise", (1, 2000, 5))]
    for kind, (N, m, k) in cases:
        C = synthetic_volume(N, m, k) if kind == "route" else np.random.default_rng(5).random((N, m, 2 * k + 1))
        nodes = N * m * (2 * k + 1)
        bound = nodes * 8 / stream
        for formulation in ["paper", "exact"]:
            eta = 0.01 if kind == "route" else 1.0
            net = build_network(C, eta, formulation)
            sh, oc, inf = _check(net.shift[0], net.occ_j[0], formulation)
            ex = formulation == "exact"
            now = lambda: kernels.chain_dp(sh, oc, inf, ex)
            fns = [now] + ([lambda: ref["kernels"].chain_dp(sh, oc, inf, ex)] if ref else [])
            for fn in fns:
                fn()  # warm-up
            sol = now()
            if ref:
                old = fns[1]()
                # the value and the certificate; labels can differ where two paths tie (the
                # backtrack's tie rule is the forward scans' since the choices are kept)
                assert (sol[2], sol[3]) == (old[2], old[3]), "the compiled DP changed its results"
            t_np, _ = best_of(lambda: kernels.chain_dp_numpy(sh, oc, inf, ex), 3 if m > 5000 else 5)
            floor_cols = ["", "", ""]
            if floors:
                out = np.zeros_like(sh)
                w = np.concatenate([[0.0], np.cumsum(oc[0, 1:sh.shape[1]])]) if oc.size and not inf else np.zeros(sh.shape[1])
                floor_fns = [lambda: floors[0](sh, oc, out), lambda: floors[1](sh, out), lambda: floors[2](sh, w, out)]
                for f in floor_fns[1:]:
                    f()  # compiles (or loads its cache) before the clock runs
                times = side_by_side(fns + floor_fns, 5, time.thread_time)
                floor_cols = [f"{t / bound:.1f}x" for t in times[-3:]]
            else:
                times = side_by_side(fns, 5, time.thread_time)
            t_call, _ = best_of(lambda: chain_dp(net.shift[0], net.occ_j[0], formulation), 5)
            peak = peak_bytes(now)
            t_sw = ""
            if not sol[3]:
                g = sol[0]
                t_sw_np, _ = best_of(lambda: kernels.chain_sweeps_numpy(g.copy(), sh, oc, inf, sol[2], 10_000), 1)
                t_sw_jit, _ = best_of(lambda: kernels.chain_sweeps(g.copy(), sh, oc, inf, sol[2], 10_000), 3)
                t_sw = f"{t_sw_np:.4f} / {t_sw_jit:.5f}"
            t_mf, _ = best_of(lambda: solve(net, "maxflow"), 3)
            rows.append([kind, f"({N}, {m}, {k})", formulation, f"{bound * 1e3:.4f}", f"{t_np * 1e3:.3f}", _ratio(t_np, bound),
                         f"{times[0] * 1e3:.3f}", _ratio(times[0], bound),
                         *_ref_cols(times[0], times[1] if ref else None, bound), *floor_cols,
                         f"{peak / 2**20:.1f}", f"{peak / nodes:.0f}", f"{t_call * 1e3:.3f}",
                         f"{t_mf * 1e3:.3f}", f"{t_mf / t_call:.1f}x", "yes" if sol[3] else "no", t_sw])
    ref_head = [f"{rev} (ms)", f"{rev} / bound", f"{rev} / now"] if ref else []
    print(table(["volume", "(N, m, k_max)", "formulation", "bound (ms)", "numpy DP (ms)", "numpy / bound",
                 "compiled DP (ms)", "compiled / bound", *ref_head, "traffic floor / bound", "scan floor / bound", "values floor / bound",
                 "peak (MB)", "peak B/node",
                 "chain_dp() with checks (ms)", "PyMaxflow (ms)", "PyMaxflow / chain_dp()", "certified",
                 "sweeps numpy / compiled (s)"], rows))
    print("\nWhy the compiled DP stays above 3x the bound (issue 16 item 1; measured on 2-core AMD EPYC, Zen 2): "
          "the traffic floor alone is what reading the DP's two inputs costs (plus a gaps-sized write, which the kernel "
          "now makes only where the paper's certificate fails); the scan floor is the forward pass's two running minima "
          "alone, ~0.8 ns per element and scan. The kernel keeps one choice per level (two bytes) so that the backtrack "
          "reads one choice per column instead of an argmin over every level (1.1-1.8 ns per level before), but then "
          "both scans carry their arguments: a running minimum with its argument measured alone costs ~1.3 ns per "
          "element (a compare and two selects; as branches, or interleaving the two scans, no faster), so two of them "
          "are ~4x the bound by themselves. Numba exposes no in-register (shuffle) scan, so the scans stay scalar. "
          "Against the former kernel (values only, backtrack by argmin): 2x faster at k_max 60, ~0.8x at k_max 5, where "
          "a column is 10 levels and the per-column work weighs more. The values floor is the least a numba kernel of "
          "this DP does, and it is above 3x on every row by itself (4-6x): its four loops are 0.3-0.6 ns per level each "
          "when timed alone, but numba's code does not overlap them across a column's dependency. Other layouts measured "
          "(2026-12-18, all with the same labels and values): three flag bits per level and a backtrack that walks to the "
          "scan's last new minimum, 0.6-1.2x of this kernel (the walk is long where a free rise keeps the minimum from far "
          "below); separate vector passes with the coordinates of 8 columns summed side by side, 0.5-1.0x; unsigned "
          "indices, 0.7-1.0x.\n")
    print()


def _velocity_chain_before(kern, u, delta, ds, pen):
    """What velocity.chain_dp ran at ``kern``'s revision: its compiled chain kernel where it has one,
    else (before the compiled backtrack) its forward kernel, then numpy."""
    if hasattr(kern, "velocity_chain"):
        return kern.velocity_chain(u, delta, ds, pen)
    D, back = kern.velocity_forward(u, delta, ds, pen)
    B, m, _ = back.shape
    labels = np.empty((B, m), dtype=np.int64)
    labels[:, -1] = np.argmin(D, axis=1)
    value = D[np.arange(B), labels[:, -1]]
    for j in range(m - 1, 0, -1):
        labels[:, j - 1] = labels[:, j] + delta[j - 1] - back[np.arange(B), j, labels[:, j]]
    return labels, value


def bench_velocity_limits(stream: float, ref: dict | None, rev: str) -> None:
    from aligner import kernels

    ref = ref if ref and "kernels" in ref else None
    print("## The velocity DP against the bandwidth bound\n")
    print(f"bound = B m K (8 + 1) B / {stream / 1e9:.1f} GB/s: read the unaries once, write one byte of choice per "
          "node. `chain`: forward pass and backtrack (what velocity.chain_dp runs); `forward`: the forward kernel "
          "alone (velocity_forward, int16 choices out). Best of 5 by the thread's CPU time, run in turns. "
          "A column costs a fixed ~25-40 ns (offsets and penalties of its advances, the vector loop's alias checks, "
          "the backtrack's dependent loads) besides ~1 cycle per 4 levels per advance: the `(1, 10000, 1)` row "
          "measures that floor, which is why the small-K rows stay above 3x (at K = 21 the bound is 13 ns a column)."
          f"{' `' + rev + '` chain = what velocity.chain_dp ran at that revision (its compiled chain, or its forward kernel and the numpy backtrack).' if ref else ''}\n")
    rows = []
    rng = np.random.default_rng(4)
    for B, m, K, nd in [(2, 3600, 41, 5), (5, 900, 101, 5), (1, 10000, 21, 4), (1, 3600, 121, 5), (1, 10000, 1, 4)]:
        u = rng.random((B, m, K))
        delta = np.ones(m - 1, dtype=np.int64)
        ds = np.arange(nd)
        pen = rng.random((B, m - 1, nd))
        nodes = B * m * K
        bound = nodes * 9 / stream
        fns = [lambda: kernels.velocity_chain(u, delta, ds, pen), lambda: kernels.velocity_forward(u, delta, ds, pen)]
        if ref:
            fns += [lambda: _velocity_chain_before(ref["kernels"], u, delta, ds, pen),
                    lambda: ref["kernels"].velocity_forward(u, delta, ds, pen)]
        outs = [fn() for fn in fns]  # warm-up, and the results side by side
        if ref:
            assert np.array_equal(outs[0][0], outs[2][0]) and np.array_equal(outs[0][1], outs[2][1])
            assert np.array_equal(outs[1][0], outs[3][0]) and np.array_equal(outs[1][1], outs[3][1])
        t_np, _ = best_of(lambda: kernels.velocity_forward_numpy(u, delta, ds, pen), 3)
        t = side_by_side(fns, 5, time.thread_time)
        peak = peak_bytes(fns[0])
        extra = [f"{t[2] * 1e3:.3f}", _ratio(t[2], bound), f"{t[2] / t[0]:.1f}x", f"{t[3] * 1e3:.3f}",
                 f"{t[3] / t[1]:.1f}x"] if ref else []
        rows.append([f"({B}, {m}, {K}), {nd} advances", f"{bound * 1e3:.3f}", f"{t_np * 1e3:.2f}", _ratio(t_np, bound),
                     f"{t[0] * 1e3:.3f}", _ratio(t[0], bound), f"{t[1] * 1e3:.3f}", _ratio(t[1], bound), *extra,
                     f"{peak / 2**20:.1f}", f"{peak / nodes:.1f}"])
    ref_head = [f"{rev} chain (ms)", f"{rev} chain / bound", f"{rev} / now (chain)", f"{rev} forward (ms)",
                f"{rev} / now (forward)"] if ref else []
    print(table(["(B, m, K)", "bound (ms)", "numpy forward (ms)", "numpy / bound", "chain (ms)", "chain / bound",
                 "forward (ms)", "forward / bound", *ref_head, "peak (MB)", "peak B/node"], rows))
    print()


def _graph_memory(tree: Path, volume: Path, formulation: str) -> dict:
    """Memory and time of solve_maxflow on a built network, in a fresh process of ``tree``'s code.

    The kernel's peak-RSS mark is reset (``/proc/self/clear_refs``) after the network is
    built, so the growth is the solver's alone; ``all`` counts from before the volume is read.
    """
    import json

    code = (
        "import json, sys, time; import numpy as np; "
        f"sys.path.insert(0, {str(tree)!r}); "
        "from aligner.network import build_network; from aligner.solvers import solve_maxflow; "
        "hwm = lambda: int([l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1]); "
        "rss = lambda: int([l for l in open('/proc/self/status') if l.startswith('VmRSS')][0].split()[1]); "
        f"r0 = rss(); C = np.load({str(volume)!r}); "
        f"net = build_network(C, 0.01, {formulation!r}); "
        "r1 = rss(); open('/proc/self/clear_refs', 'w').write('5'); t = time.perf_counter(); cut = solve_maxflow(net); "
        "t = time.perf_counter() - t; r2 = hwm(); "
        "print(json.dumps({'nodes': net.num_nodes, 'graph_kb': r2 - r1, 'all_kb': r2 - r0, "
        "'seconds': t, 'build': cut.build_seconds, 'solve': cut.solve_seconds}))"
    )
    env = {**os.environ, "PYTHONPATH": str(tree)}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env, cwd=tree)
    return json.loads(res.stdout.strip().splitlines()[-1])


def bench_graph_memory(before: Path | None, stream: float) -> None:
    from aligner.network import BK_ARC_BYTES, BK_NODE_BYTES, edge_count, estimate_memory

    print("## Max-flow graphs: bytes per node and time against the bandwidth bound\n")
    print("Each row in a fresh process: peak RSS growth of `solve_maxflow` on a built network (the graph: "
          "PyMaxflow's nodes and arcs plus the solver's temporaries) and of the whole pipeline (cost volume, "
          f"network, graph). bound = one streaming pass over the graph's arcs and nodes at {stream / 1e9:.1f} GB/s "
          "(BK touches every arc at least once). Target: <= 250 B/node for the paper graph.\n")
    rows = []
    import tempfile

    trees = [("now", ROOT)] + ([("before", before)] if before else [])
    for N, m, k in [(5, 900, 50), (5, 3000, 50)]:
        volume = Path(tempfile.mkdtemp()) / "volume.npy"
        np.save(volume, synthetic_volume(N, m, k, D=64))
        for formulation in ["paper", "exact"]:
            est = estimate_memory((N, m, 2 * k + 1), formulation)
            for label, tree in trees:
                r = _graph_memory(tree, volume, formulation)
                nodes = r["nodes"]
                graph_bytes = BK_NODE_BYTES * nodes + 2 * BK_ARC_BYTES * edge_count((N, m, 2 * k + 1))
                bound = graph_bytes / stream
                per = r["graph_kb"] * 1024 / nodes
                rows.append([f"({N}, {m}, {k})", f"{nodes:,}", formulation, label, f"{r['build']:.3f}", f"{r['solve']:.3f}",
                             f"{bound * 1e3:.2f}", _ratio(r["build"] + r["solve"], bound), f"{per:.0f}",
                             f"{r['all_kb'] * 1024 / nodes:.0f}", f"{est / nodes:.0f}",
                             ("yes" if per <= 250 else "NO") if formulation == "paper" else ""])
        volume.unlink()
        volume.parent.rmdir()
    print(table(["(N, m, k_max)", "nodes", "formulation", "code", "build (s)", "solve (s)", "bound (ms)", "time / bound",
                 "graph B/node (measured)", "pipeline B/node", "estimate B/node (check_memory)", "<= 250"], rows))
    print()


def _products_per_node(mod, k: int) -> float:
    """Dot products ``mod``'s cost volume computes per node of the band (away from the ends)."""
    K = 2 * k + 1
    if hasattr(mod, "_segments"):  # fixed tiles along the diagonal
        return (mod.TILE_ROWS + 2 * mod._segments(k)[0]) / K
    return (max(128, 2 * k) + 2 * k) / K  # band-sized blocks


def _exact_products_per_node(mod, k: int) -> float:
    """Dot products ``band_cost`` (exact cosines, float64 BLAS on blocks of test rows)
    computes per node of a diagonal band: a block of B rows meets B + 2k reference frames."""
    import inspect

    B = inspect.signature(mod.band_cost).parameters["block"].default
    return (B + 2 * k) / (2 * k + 1)


def bench_cost_limits(flops: float, stream: float, ref: dict | None, rev: str) -> None:
    from aligner import costs

    ref = ref if ref and "costs" in ref else None
    N, m, D = 5, 900, 4000
    print("## Cost volume against the sgemm bound\n")
    print(f"bound = max(2 N m (2k+1) D / {flops / 1e9:.0f} GFLOP/s, descriptor bytes / {stream / 1e9:.1f} GB/s); "
          f"best of 5 run in turns ({'CPU time of the thread' if ONE_THREAD else 'wall clock'}), {N} references of {m} float32 descriptors. Products per node: what the "
          "band's blocks multiply over what the band needs. `cost_volume`: BLAS tiles of fixed shapes (the paper's and exact graph's volume: no numba start-up), "
          "split into its two passes: the norms (which are also the finite check, over every descriptor before the first product, so that bad input is refused "
          "before any work) and the tile products (their BLAS rate: the products the tiles multiply, per second). `band_cost`: the same band as "
          "the velocity path computes it (exact cosines: float64 BLAS on rows rounded to 2^-24, the same bits on any machine; same costs within ~1e-6, not the "
          "same bits, as cost_volume); it is called once per reference, as the velocity path does, so it reads (and rounds) the test descriptors once per "
          "reference: `per-reference reads / bound` is that traffic at the measured bandwidth. Peak: RSS growth of one cost_volume call.\n")
    rng = np.random.default_rng(2)
    rows = []
    test = rng.random((m, D), dtype=np.float32)
    refs = [rng.random((m, D), dtype=np.float32) for _ in range(N)]
    unit_test = test / np.linalg.norm(test, axis=1, keepdims=True)
    unit_refs = [r / np.linalg.norm(r, axis=1, keepdims=True) for r in refs]
    summary = {}
    for k in [50, 20, 8, 5, 1]:
        K = 2 * k + 1
        nodes = N * m * K
        bound = max(2 * nodes * D / flops, (N + 1) * m * D * 4 / stream)
        fns = [lambda: costs.cost_volume(test, refs, k)] + ([lambda: ref["costs"].cost_volume(test, refs, k)] if ref else [])
        outs = [fn() for fn in fns]  # also compiles the kernels before the clock runs
        t = side_by_side(fns, 5, _blas_clock())
        peak = peak_bytes(fns[0])
        # cost_volume's two passes, timed alone
        scratch = np.empty((N, m, K))
        t_norm, t_prod = side_by_side([lambda: [costs._row_norms(a, "x") for a in [test, *refs]],
                                       lambda: costs._band_dots(test, refs, k, 4096, scratch)], 5, _blas_clock())
        rate = _products_per_node(costs, k) * 2 * nodes * D / t_prod
        extra = []
        if ref:
            diff = np.abs(outs[0] - outs[1])
            extra = [f"{t[1] * 1e3:.1f}", _ratio(t[1], bound), f"{t[1] / t[0]:.1f}x", f"{_products_per_node(ref['costs'], k):.1f}x",
                     f"{diff.max():.1e}", f"{(diff / outs[1]).max():.1e}", f"{(diff > 0).mean():.0%}"]
        # the same band as the velocity path computes it
        centre = np.arange(m)
        band = [lambda: [costs.band_cost(unit_test, r, centre, k) for r in unit_refs]]
        tb = side_by_side(band, 5, _blas_clock())[0]
        per_ref_reads = 2 * N * m * D * 4 / stream
        rows.append([f"({N}, {m}, {k}), D = {D}", f"{bound * 1e3:.1f}", f"{t[0] * 1e3:.1f}", _ratio(t[0], bound),
                     f"{_products_per_node(costs, k):.1f}x", f"{t_norm * 1e3:.1f} ({_ratio(t_norm, bound)})",
                     f"{t_prod * 1e3:.1f} ({_ratio(t_prod, bound)})", f"{rate / 1e9:.0f}", *extra, f"{tb * 1e3:.1f}", _ratio(tb, bound),
                     f"{_exact_products_per_node(costs, k):.1f}x", _ratio(per_ref_reads, bound), f"{peak / 2**20:.1f}", f"{peak / nodes:.0f}"])
        summary[k] = (t[0] / bound, t_norm / bound, t_prod / bound, rate, tb / bound, per_ref_reads / bound)
    ref_head = [f"{rev} (ms)", f"{rev} / bound", f"{rev} / now", f"{rev} products per node", f"max |now - {rev}|",
                "max relative", "nodes whose bits changed"] if ref else []
    print(table(["volume", "bound (ms)", "cost_volume (ms)", "cost_volume / bound", "products per node", "norms pass (ms, / bound)",
                 "tile products (ms, / bound)", "tile GFLOP/s", *ref_head,
                 "band_cost (ms)", "band_cost / bound", "band_cost products per node", "per-reference reads / bound",
                 "peak (MB)", "peak B/node"], rows))
    for k in (5, 20):
        cv, nrm, prod, rate, kern, reads = summary[k]
        nodes = N * m * (2 * k + 1)
        bound = max(2 * nodes * D / flops, (N + 1) * m * D * 4 / stream)
        at_peak = _products_per_node(costs, k) * 2 * nodes * D / flops / bound  # the tiles' products at the 2000^3 sgemm rate
        need = at_peak / max(1e-9, 3 - nrm)  # the share of the sgemm rate the tiles would need for 3x
        print(f"\nk = {k}: `cost_volume` {cv:.1f}x the bound; timed alone, its norms pass takes {nrm:.1f}x and its tile products {prod:.1f}x "
              f"({_products_per_node(costs, k):.1f}x the band's products at {rate / 1e9:.0f} GFLOP/s, {rate / flops:.0%} of the sgemm rate). "
              f"At the full sgemm rate the tiles' products would take {at_peak:.1f}x, so 3x needs them at {need:.0%} of it"
              + (" (out of reach for float32 BLAS tiles)" if need > 1 else "")
              + f". band_cost (exact, float64): {kern:.1f}x; it multiplies {_exact_products_per_node(costs, k):.1f}x the band's products at "
              f"{_exact_products_per_node(costs, k) * 2 * nodes * D / (kern * bound) / 1e9:.0f} GFLOP/s, and its per-reference reads alone take {reads:.1f}x.")
    print()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip networkx at (5, 900, 50) (~20 s)")
    ap.add_argument("--limits", action="store_true", help="only the tables against the machine's limits")
    ap.add_argument("--before", "--compare-ref", metavar="REV", dest="before",
                    help="the limit tables also for this git revision's kernels and cost volume (loaded side by side, "
                         "same inputs, same run) and its graphs (fresh processes)")
    args = ap.parse_args()
    threads = os.environ.get("OPENBLAS_NUM_THREADS", "unset")
    print(f"# bench_aligner (seed {SEED}, {os.cpu_count()} cores, numpy {np.__version__}, OPENBLAS_NUM_THREADS={threads})\n")
    flops, stream = measure_limits()
    print(f"Limits measured now: sgemm {flops / 1e9:.0f} GFLOP/s (2000^3 float32, BLAS threads as set; "
          f"{'CPU time' if ONE_THREAD else 'wall clock'}), streaming read {stream / 1e9:.1f} GB/s (sum of 256 MiB, "
          "CPU time); issue 16's figures for this machine class: "
          f"{SGEMM_FLOPS / 1e9:.0f} GFLOP/s with threads, {STREAM_BYTES / 1e9:.0f} GB/s. Bounds below use the measured ones.\n")
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        before, ref, rev = None, None, args.before or ""
        if args.before:
            before, ref = load_revision(args.before, Path(tmp))
        bench_dp_limits(stream, ref, rev)
        bench_velocity_limits(stream, ref, rev)
        bench_cost_limits(flops, stream, ref, rev)
        bench_graph_memory(before, stream)
    if args.limits:
        return 0
    bench_solvers(args.quick)
    bench_dp()
    bench_inputs()
    bench_one_sided()
    bench_velocity()
    return 0


if __name__ == "__main__":
    sys.exit(main())
