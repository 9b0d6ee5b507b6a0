"""A suite that cannot be fit by accident: many long, re-timed, partial and multi-reference
cases from real runs, split by seed into a tuning half and a check half.

A synchronised dataset proves nothing about matching (the diagonal is its answer), and a
suite of short runs cannot tell a method that generalises from one fit to it. Every case
here is built from real frames by *indexing* their descriptors (re-timing never creates
a frame, so the truth stays exact): test frame ``j`` shows source frame ``test_index[j]``,
reference ``i``'s frame ``r`` shows source frame ``ref_index[i][r]``, and the true match
of a test frame in a reference is the reference frame showing the same source frame
(none, when the reference does not cover it).

Cases (:func:`build_cases`): synchronised; the test at 2x, 3x and 0.5x; a smooth 0.4-2x;
stop-and-go; two speeds; the test covering a middle third; the test longer than the
reference; a detour (the test leaves the route for a stretch the reference never saw, then
comes back further on); two to four references of different coverage and speed. Each kind
is built for both directions of a pair of conditions and for several seeds; even seeds
are the **tuning** half, odd seeds the **check** half. Every constant of the default was
chosen on the tuning half; the check half is reported beside it.

For the default (``formulation="global"``) the suite also runs the **model check**: the
energy of the ground-truth path under the model against the energy of the path returned.
Found < truth means the model prefers a wrong path (no search can fix that); truth < found
means the search missed the optimum (the exact search never does).
"""
from __future__ import annotations

import importlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from .matches import Matches

#: test frames within this many frames of the true match are right (VPR-Bench's +-2)
TOLERANCE = 2
#: where the real runs live, relative to the project root
SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"

#: the long generated sources: name -> their runs, in the preset's order. Their frames are in
#: the suite's cache, rendered on first use by :data:`GENERATOR`, a module of the package that
#: may import the renderer (``aligner`` does not), reached by name only when one is asked for
GENERATED: dict[str, tuple[str, ...]] = {"generated": ("day", "dusk", "winter"), "generated64": ("day", "dusk", "winter")}
GENERATOR = "placeenv.suite_sources"
#: the sources: name -> (folder below the data root, run names, working size or None)
SOURCES: dict[str, tuple[str, tuple[str, ...], tuple[int, int] | None]] = {
    "nordland": ("nordland_trimmed_first_half", ("summer", "winter"), None),
    "gardens": ("gardens_point_walking", ("day_left", "day_right", "night_right"), (320, 180)),
    **{name: (f"<cache>/suite ({GENERATOR})", runs, None) for name, runs in GENERATED.items()},
}

KINDS = ("sync", "double", "triple", "half", "smooth", "stop_go", "two_speeds", "middle_third", "test_longer",
         "detour", "multi_ref")


class SuiteError(ValueError):
    """A suite that cannot be built or run; the message names what."""


@dataclass
class Case:
    """One test run against its references, with exact truth.

    Attributes:
        name: ``source/kind/test->ref/seed``.
        half: "tuning" or "check".
        source, test_run, ref_runs: where the frames come from.
        test_index: ``(m,)`` source frame of every test frame.
        ref_index: per reference ``(n_i,)`` source frame of every frame.
    """

    name: str
    half: str
    source: str
    kind: str
    seed: int
    test_run: str
    ref_runs: tuple[str, ...]
    test_index: np.ndarray
    ref_index: tuple[np.ndarray, ...]

    def truth(self) -> np.ndarray:
        """``(N, m)`` the true frame of each test frame in each reference: the reference frame
        nearest in source frames (the first of equals), -1 where the test's source frame lies
        outside the stretch the reference covers. A reference's frames sample its stretch
        at their spacing, so the stretch reaches half a spacing past its first and last
        frames: a reference at 2x that shows source frames 0, 2, .., 1786 covers 1787 (its
        frame 1786 is one source frame away), which an earlier version called "no match"."""
        out = np.full((len(self.ref_index), len(self.test_index)), -1, dtype=np.int64)
        for i, idx in enumerate(self.ref_index):
            order = np.argsort(idx, kind="stable")
            srt = idx[order]
            pos = np.clip(np.searchsorted(srt, self.test_index), 1, len(srt) - 1) if len(srt) > 1 else np.zeros(len(self.test_index), np.int64)
            left, right = srt[np.maximum(pos - 1, 0)], srt[pos]
            pick = np.where(np.abs(self.test_index - left) <= np.abs(right - self.test_index), order[np.maximum(pos - 1, 0)], order[pos])
            u = np.unique(srt)
            reach_lo = (u[1] - u[0]) // 2 if len(u) > 1 else 0
            reach_hi = (u[-1] - u[-2]) // 2 if len(u) > 1 else 0
            inside = (self.test_index >= u[0] - reach_lo) & (self.test_index <= u[-1] + reach_hi)
            out[i] = np.where(inside, pick, -1)
        return out

    def covered(self) -> np.ndarray:
        """``(m,)`` the test frame has a true match in some reference."""
        return (self.truth() >= 0).any(axis=0)


# --------------------------------------------------------------------------- re-timings


def _smooth(n: int, rng: np.random.Generator, lo: float = 0.4, hi: float = 2.0) -> np.ndarray:
    idx, s, t = [], 0.0, 0
    phase, period = rng.uniform(0, 2 * np.pi), rng.uniform(150, 400)
    mid, amp = (hi + lo) / 2, (hi - lo) / 2
    while s < n - 0.5:
        idx.append(int(round(s)))
        s += mid + amp * np.sin(phase + 2 * np.pi * t / period)
        t += 1
    return np.minimum(np.asarray(idx, dtype=np.int64), n - 1)


def _stop_go(n: int, rng: np.random.Generator) -> np.ndarray:
    idx: list[int] = []
    f = 0
    while f < n:
        drive = int(rng.integers(40, 160))
        idx.extend(range(f, min(n, f + drive)))
        f += drive
        if f >= n:
            break
        idx.extend([f - 1] * int(rng.integers(8, 40)))
    return np.asarray(idx, dtype=np.int64)


def _segment(total: int, length: int, rng: np.random.Generator) -> np.ndarray:
    length = min(length, total)
    start = int(rng.integers(0, total - length + 1))
    return np.arange(start, start + length)


def _case_indices(kind: str, total: int, rng: np.random.Generator) -> tuple[np.ndarray, list[np.ndarray]]:
    """(test source frames, [reference source frames ...]) of one case: the kind's re-timing
    of a seeded stretch of the route (at least 70 % of it), so that no two seeds, and no two
    halves, share a case."""
    keep = int(total * rng.uniform(0.7, 1.0))
    start = int(rng.integers(0, total - keep + 1))
    test, refs = _case_stretch(kind, keep, rng)
    return test + start, [r + start for r in refs]


def _case_stretch(kind: str, total: int, rng: np.random.Generator) -> tuple[np.ndarray, list[np.ndarray]]:
    full = np.arange(total)
    if kind == "sync":
        return full, [full]
    if kind == "double":
        return full[:: 2], [full]
    if kind == "triple":
        return full[:: 3], [full]
    if kind == "half":
        seg = _segment(total, total // 2, rng)
        return np.repeat(seg, 2), [full]
    if kind == "smooth":
        return _smooth(total, rng), [full]
    if kind == "stop_go":
        return _stop_go(total, rng), [full]
    if kind == "two_speeds":
        a = int(total * rng.uniform(0.3, 0.6))
        return np.concatenate([np.arange(0, a), np.arange(a, total, 2)]), [full]
    if kind == "middle_third":
        return np.arange(total // 3, 2 * total // 3), [full]
    if kind == "test_longer":
        # the reference covers the middle ~half; the test the whole route
        a = int(total * rng.uniform(0.2, 0.3))
        return full, [np.arange(a, a + total // 2)]
    if kind == "detour":
        # the reference drives [0, b); the test drives [0, a), then a stretch of the route the
        # reference never saw ([b, b + L), a detour), then comes back at c > a and goes on
        b = int(total * 0.7)
        a = int(b * rng.uniform(0.25, 0.45))
        L = int(rng.integers(60, 160))
        c = a + int(rng.integers(20, 120))
        test = np.concatenate([np.arange(0, a), np.arange(b, min(total, b + L)), np.arange(c, b)])
        return test, [np.arange(0, b)]
    if kind == "multi_ref":
        # 2-4 references of different coverage and speed; together they cover the test's route
        N = int(rng.integers(2, 5))
        refs = []
        for i in range(N):
            start = int(rng.uniform(0, 0.5) * total) if i else 0
            end = total if i == N - 1 else int(rng.uniform(0.6, 1.0) * total)
            seg = np.arange(start, max(end, start + total // 4))
            seg = seg[seg < total]
            speed = rng.choice([0.5, 1.0, 1.0, 2.0])
            if speed == 0.5:
                seg = np.repeat(seg, 2)
            elif speed == 2.0:
                seg = seg[::2]
            refs.append(seg)
        return full, refs
    raise SuiteError(f"unknown case kind {kind!r}; known: {', '.join(KINDS)}")


def build_cases(sources: Sequence[str] = ("nordland", "gardens"), seeds: Sequence[int] = (0, 1), kinds: Sequence[str] = KINDS,
                data_root: Path | None = None) -> list[Case]:
    """Every (source, kind, direction, seed) case; the frame counts come from the folders."""
    from .sequences import list_images

    root = Path(data_root) if data_root is not None else SHARED_DATA
    cases = []
    for source in sources:
        if source not in SOURCES:
            raise SuiteError(f"unknown source {source!r}; known: {', '.join(SOURCES)}")
        _, runs, _ = SOURCES[source]
        counts = {r: len(list_images(run_folder(source, r, root))) for r in runs}
        pairs = [(runs[0], runs[1]), (runs[1], runs[0])] if len(runs) == 2 else \
            [(runs[0], runs[2]), (runs[2], runs[1]), (runs[1], runs[0])]
        for kind in kinds:
            for p, (test_run, ref_run) in enumerate(pairs):
                for seed in seeds:
                    case_seed = seed * 1000 + KINDS.index(kind) * 10 + p
                    rng = np.random.default_rng(case_seed)
                    total = min(counts[test_run], counts[ref_run])
                    test_idx, refs = _case_indices(kind, total, rng)
                    ref_runs = (ref_run,) * len(refs)
                    if kind == "multi_ref" and len(runs) > 2:
                        others = [r for r in runs if r != test_run]
                        ref_runs = tuple(others[i % len(others)] for i in range(len(refs)))
                    cases.append(Case(
                        name=f"{source}/{kind}/{test_run}->{'+'.join(dict.fromkeys(ref_runs))}/s{seed}",
                        half="tuning" if seed % 2 == 0 else "check", source=source, kind=kind, seed=case_seed,
                        test_run=test_run, ref_runs=ref_runs, test_index=test_idx,
                        ref_index=tuple(np.asarray(r, dtype=np.int64) for r in refs)))
    return cases


# --------------------------------------------------------------------------- descriptors


def generator() -> Any:
    """The module that renders the generated sources (:data:`GENERATOR`)."""
    return importlib.import_module(GENERATOR)


def run_folder(source: str, run: str, data_root: Path | None = None) -> Path:
    """The folder of one source run's frames: below the data root, or a generated source's
    in the suite's cache (rendered there on first use)."""
    if source in GENERATED:
        return generator().run_folder(source, run)
    return (Path(data_root) if data_root is not None else SHARED_DATA) / SOURCES[source][0] / run


class DescriptorStore:
    """Each source run's descriptors, computed once per descriptor name and kept in memory
    for every case of the suite (cases index them; no frame is decoded twice)."""

    def __init__(self, data_root: Path | None = None) -> None:
        self.root = Path(data_root) if data_root is not None else SHARED_DATA
        self._mem: dict[tuple[str, str, str], np.ndarray] = {}

    def get(self, source: str, run: str, descriptor: str) -> np.ndarray:
        key = (source, run, descriptor)
        if key not in self._mem:
            from .descriptors import get_extractor
            from .sequences import load_sequence

            seq = load_sequence(run_folder(source, run, self.root), size=SOURCES[source][2])
            self._mem[key] = np.asarray(get_extractor(descriptor)(seq.images), dtype=np.float32)
        return self._mem[key]


# --------------------------------------------------------------------------- methods


@dataclass
class Method:
    """A matcher of descriptors: ``fn(test_desc, [ref_desc, ...]) -> Matches``."""

    name: str
    descriptor: str
    fn: Callable[[np.ndarray, list[np.ndarray]], Matches]


def _global(t: np.ndarray, refs: list[np.ndarray]) -> Matches:
    from .global_align import align_global

    return align_global(t, refs)


def _velocity(t: np.ndarray, refs: list[np.ndarray]) -> Matches:
    from .velocity_align import align_velocity

    return align_velocity(t, refs)


def _baseline(name: str, conf: dict[str, Any] | None = None) -> Callable[[np.ndarray, list[np.ndarray]], Matches]:
    def run(t: np.ndarray, refs: list[np.ndarray]) -> Matches:
        from .baselines import get_baseline as get

        return get(name).match(t, refs, conf)

    return run


def methods() -> dict[str, Method]:
    """The registered matchers the suite runs by name."""
    from .global_align import DEFAULT_DESCRIPTOR

    return {
        "default": Method("default", DEFAULT_DESCRIPTOR, _global),
        "velocity": Method("velocity", "hog", _velocity),
        "dag": Method("dag", "hog", _baseline("dag")),
        "dag-no-hidden": Method("dag-no-hidden", "hog", _baseline("dag", {"hidden_cost": 1e9})),
        "seqslam": Method("seqslam", "seqslam", _baseline("seqslam")),
        "nearest": Method("nearest", "hog", _baseline("nearest")),
    }


def resolve_method(spec: str) -> Method:
    """A registered name, or ``module:function`` (a function of descriptors; its module may
    set ``DESCRIPTOR``, else the default's descriptor is used)."""
    known = methods()
    if spec in known:
        return known[spec]
    if ":" in spec:
        mod_name, _, fn_name = spec.partition(":")
        try:
            mod = importlib.import_module(mod_name)
        except ImportError as e:
            raise SuiteError(f"--method {spec}: cannot import module {mod_name!r} ({e})") from None
        fn = getattr(mod, fn_name, None)
        if not callable(fn):
            raise SuiteError(f"--method {spec}: module {mod_name!r} has no function {fn_name!r}")
        return Method(spec, getattr(mod, "DESCRIPTOR", known["default"].descriptor), fn)
    raise SuiteError(f"unknown method {spec!r}; known: {', '.join(known)}, or module:function")


# --------------------------------------------------------------------------- scoring


@dataclass
class CaseResult:
    case: str
    half: str
    method: str
    accuracy: float
    frames: int
    no_match_frames: int
    no_match_auc: float | None
    seconds: float
    model: dict[str, Any] = field(default_factory=dict)


def accuracy(case: Case, result: Matches, tol: int = TOLERANCE) -> float:
    """Share of test frames answered right: a frame with a true match is right when its
    global pick shows a place within ``tol`` frames of the test frame's (in source frames:
    the re-timed frames' own spacing), a frame without one when the matcher abstains (its
    ``matched`` is False; a matcher that never abstains is wrong on every such frame). A
    frame not matched, or picked in a reference that does not cover it, is wrong."""
    truth = case.truth()
    has = (truth >= 0).any(axis=0)
    matched = getattr(result, "matched", None)
    r = np.asarray(result.best_ref)
    f = np.asarray(result.best_frame)
    ok = (r >= 0) & (f >= 0)
    if matched is not None:
        ok &= np.asarray(matched, bool)
    src = np.full(len(r), -(10**9))
    for i, idx in enumerate(case.ref_index):
        sel = ok & (r == i) & (f < len(idx)) & (truth[i] >= 0)
        src[sel] = idx[f[sel]]
    ok &= np.abs(src - case.test_index) <= tol
    abstained = ~np.asarray(matched, bool) if matched is not None else (r < 0) | (f < 0)
    return float(np.where(has, ok, abstained).mean())


def roc_auc(scores: np.ndarray, positive: np.ndarray) -> float | None:
    """Area under the ROC curve of ``scores`` (higher: more positive); None without both classes."""
    positive = np.asarray(positive, bool)
    if positive.all() or not positive.any():
        return None
    from scipy.stats import rankdata

    ranks = rankdata(scores)
    n1, n0 = int(positive.sum()), int((~positive).sum())
    return float((ranks[positive].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def model_check(case: Case, t_desc: np.ndarray, r_descs: list[np.ndarray], result: Matches) -> dict[str, Any]:
    """The default's energy of the truth's path and of the returned path (module docstring)."""
    from .global_align import energy_of, global_costs

    # the costs the default searched, when it kept them (computing them is most of its time)
    kept = getattr(result, "cost", None)
    cost = kept[0] if getattr(result, "formulation", None) == "global" and kept is not None else global_costs(t_desc, r_descs)
    lengths = [len(r) for r in r_descs]
    truth = case.truth()
    # the truth's path: per frame the first reference that covers it (the model may pick
    # any; the cheapest is the fairest to the truth), else hidden
    m = truth.shape[1]
    offsets = np.cumsum([0] + lengths)[:-1]
    t_ref = np.full(m, -1)
    t_frame = np.full(m, -1)
    for j in range(m):
        best = None
        for i in range(len(lengths)):
            f = truth[i, j]
            if f >= 0:
                c = int(cost[j, offsets[i] + f])
                if best is None or c < best:
                    best, t_ref[j], t_frame[j] = c, i, f
    e_truth = energy_of(cost, lengths, t_ref, t_frame)
    path_ref = getattr(result, "path_ref", result.best_ref)
    path_frame = getattr(result, "path_frame", result.best_frame)
    e_found = energy_of(cost, lengths, path_ref, path_frame)
    from .sequence_costs import SCALE

    return {"energy_truth": e_truth, "energy_found": e_found, "gap_per_frame": (e_truth - e_found) / SCALE / m,
            "verdict": "model error" if e_found < e_truth else ("search error" if e_truth < e_found else "truth optimal")}


def velocity_model_check(case: Case, t_desc: np.ndarray, r_descs: list[np.ndarray]) -> dict[str, Any]:
    """The previous default's (``formulation="velocity"``) energy of the truth's path and of
    the path it returns: its costs (``1 - cos`` as z-scores on the coarse pass's row *and*
    column statistics) over the whole reference, plus its velocity prior ``eta |d - v|``
    with the eta, expected velocities and advance bounds it chose on this case.

    The velocity chain has no hidden state and aligns each reference alone, so this is
    defined on cases with one reference that covers every test frame (empty otherwise). A
    truth the prior's bounds exclude has infinite energy (the model cannot represent it: a
    model error); its search is confined to a band, so unlike the default's it can also
    miss its own optimum ("search error": the truth cheaper than what it returned).
    """
    if len(r_descs) != 1 or not case.covered().all():
        return {}
    from .products import cosines, quantise
    from .velocity_align import match_reference
    from .windows import OUTSIDE_Z, coarse_costs, unit_rows

    test, ref = unit_rows(t_desc), unit_rows(r_descs[0])
    m, n = len(test), len(ref)
    rm = match_reference(test, ref)
    cc = coarse_costs(test, ref)
    c = 1.0 - np.clip(cosines(quantise(test, "test"), quantise(ref, "reference")), -1.0, 1.0)
    frames = np.broadcast_to(np.arange(n), (m, n))
    z = cc.normalise(c, frames, np.ones((m, n), bool))
    rows = np.arange(m)
    found = rm.band.frames()[rows, rm.labels]
    d_min = min(0, int(np.diff(rm.band.centre).min(initial=0)))

    def energy(path: np.ndarray) -> float:
        d = np.diff(path)
        if ((d < d_min) | (d > rm.d_max)).any():
            return float("inf")
        inside = (path >= 0) & (path < n)
        unary = np.where(inside, z[rows, np.clip(path, 0, n - 1)], OUTSIDE_Z)
        return float(unary.sum() + rm.eta * np.abs(d - rm.expected).sum())

    e_truth, e_found = energy(case.truth()[0]), energy(found)
    return {"energy_truth": e_truth, "energy_found": e_found,
            "gap_per_frame": (e_truth - e_found) / m if np.isfinite(e_truth) else float("inf"),
            "verdict": "model error" if e_found < e_truth else ("search error" if e_truth < e_found else "truth optimal")}


def run_case(case: Case, method: Method, store: DescriptorStore, check_model: bool = False) -> CaseResult:
    base_t = store.get(case.source, case.test_run, method.descriptor)
    t_desc = base_t[case.test_index]
    r_descs = [store.get(case.source, run, method.descriptor)[idx] for run, idx in zip(case.ref_runs, case.ref_index)]
    t0 = time.perf_counter()
    result = method.fn(t_desc, r_descs)
    seconds = time.perf_counter() - t0
    truth = case.truth()
    no_match = (truth < 0).all(axis=0)
    auc = None
    evidence = getattr(result, "no_match_evidence", None)
    if no_match.any() and evidence is not None:
        auc = roc_auc(np.asarray(evidence), no_match)
    model: dict[str, Any] = {}
    if check_model and method.fn is _global:
        model = model_check(case, t_desc, r_descs, result)
    elif check_model and method.fn is _velocity:
        model = velocity_model_check(case, t_desc, r_descs)
    return CaseResult(case.name, case.half, method.name, accuracy(case, result), len(case.test_index),
                      int(no_match.sum()), auc, seconds, model)


def run_suite(cases: Sequence[Case], method_specs: Sequence[str], store: DescriptorStore | None = None,
              progress: bool = True, data_root: Path | None = None) -> list[CaseResult]:
    """Every method on every case; the model check for the default."""
    from tqdm import tqdm

    store = store or DescriptorStore(data_root)
    ms = [resolve_method(s) for s in method_specs]
    out = []
    with tqdm(total=len(cases) * len(ms), desc="suite", unit="run", disable=not progress) as bar:
        for case in cases:
            for m in ms:
                out.append(run_case(case, m, store, check_model=m.fn in (_global, _velocity)))
                bar.update()
    return out


# --------------------------------------------------------------------------- reports


def table(results: Sequence[CaseResult]) -> str:
    """Markdown: per case and method the accuracy (and no-match AUC), the tuning half beside
    the check half, means per half, and the default's model check."""
    methods_ = list(dict.fromkeys(r.method for r in results))
    by = {(r.case, r.method): r for r in results}
    cases = list(dict.fromkeys(r.case for r in results))
    half = {r.case: r.half for r in results}
    lines = []
    for h in ("tuning", "check"):
        cs = [c for c in cases if half[c] == h]
        if not cs:
            continue
        lines += [f"### {h} half ({len(cs)} cases): share within +-{TOLERANCE} frames", "",
                  "| case | frames | " + " | ".join(methods_) + " | no-match AUC | model check (truth - found, z/frame) |",
                  "|---|---:|" + "---:|" * len(methods_) + "---:|---|"]
        for c in cs:
            row = [by[(c, m)] for m in methods_ if (c, m) in by]
            d = by.get((c, methods_[0]))
            auc = "" if d is None or d.no_match_auc is None else f"{d.no_match_auc:.3f}"
            mc = f"{d.model['verdict']} ({d.model['gap_per_frame']:+.3f})" if d is not None and d.model else ""
            lines.append(f"| {c} | {row[0].frames} | " + " | ".join(f"{r.accuracy:.3f}" for r in row) + f" | {auc} | {mc} |")
        means = [np.nanmean([by[(c, m)].accuracy for c in cs if (c, m) in by]) for m in methods_]
        lines.append("| **mean** | | " + " | ".join(f"**{v:.3f}**" for v in means) + " | | |")
        checked = [by[(c, methods_[0])].model for c in cs if by[(c, methods_[0])].model]
        if checked:
            errs = sum(1 for x in checked if x["verdict"] == "model error")
            gap = float(np.mean([x["gap_per_frame"] for x in checked]))
            lines.append("")
            lines.append(f"Model check ({methods_[0]}): the model ranks a wrong path below the truth in {errs} of "
                         f"{len(checked)} cases, by {gap:.3f} z per frame on average (the exact search never misses "
                         "the model's optimum, so every miss is the model's).")
        lines.append("")
    return "\n".join(lines)


def to_json(results: Sequence[CaseResult]) -> str:
    return json.dumps([r.__dict__ for r in results], indent=1, default=float)


def figure(results: Sequence[CaseResult], path: Path) -> None:
    """Per method the accuracy of every case, tuning and check halves side by side (a PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods_ = list(dict.fromkeys(r.method for r in results))
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    for ax, h in zip(axes, ("tuning", "check")):
        rs = [r for r in results if r.half == h]
        cases = list(dict.fromkeys(r.case for r in rs))
        x = np.arange(len(cases))
        for k, m in enumerate(methods_):
            ys = [next((r.accuracy for r in rs if r.case == c and r.method == m), np.nan) for c in cases]
            ax.plot(x, ys, marker="o", ms=3, lw=0.8, label=f"{m} (mean {np.nanmean(ys):.3f})")
        ax.set_title(f"{h} half ({len(cases)} cases)")
        ax.set_xlabel("case")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    axes[0].set_ylabel(f"share of test frames within +-{TOLERANCE} frames")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp")
    fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    tmp.replace(path)
