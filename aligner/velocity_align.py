"""The tuning-free alignment: coarse pass, band, normalised costs, velocity prior, exact DP.

``formulation="velocity"`` of :func:`aligner.align` runs this for every reference:

1. **Coarse pass** (:mod:`aligner.windows`): the whole reference, subsampled so the
   problem is about 400 frames on a side; costs contrast-normalised along rows and
   columns. The run's overall velocity (reference frames per test frame) is the mean
   advance realised by a chain that expects the fastest run, :data:`PROBE_VELOCITY`
   (:func:`realised_velocity`); ``eta="auto"`` is then chosen by the evidence
   (:func:`aligner.smoothness.evidence_eta`), and the coarse chain solved with both.
2. **Band** (``k_max="auto"``): around the coarse path, so no frame is out of reach and
   the cost grows with the band; an integer ``k_max`` gives the paper's window around
   the diagonal instead.
3. **Fine chain** in the band: the normalised costs (coarse statistics of each frame's
   row and column block) and the velocity prior with the expected velocity *per
   stretch* — the coarse path's local slope — solved exactly by
   :func:`aligner.velocity.chain_dp`, with its own ``eta="auto"`` chosen by predicting
   held-out frames (:func:`aligner.smoothness.select_eta`).

References are aligned independently (each chain exact) and fused in the global pick,
which compares each chain's *normalised* costs averaged over :data:`PICK_WINDOW` frames
(:func:`sequence_score`), so every order of the references gives the same matches. The paper couples references by tying equal shifts; references move at their
own speeds, so equal shifts are wrong for them (docs/RESULTS.md measures both).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .costs import band_cost, band_from_cosines
from .kernels import velocity_twin_seconds
from .smoothness import ETA_GRID, MU_ROUNDS, evidence_eta, select_eta
from .velocity import VelocityError, chain_dp, expected_velocity, median
from .sequences import frame_threads, map_in_threads
from .windows import COARSE_STEP, MIN_HALF_WIDTH, Band, band_from_path, choose_stride, coarse_costs, diagonal_band, unit_rows

#: the velocity the probe chain expects (reference frames per test frame): the fastest
#: speed ratio considered; its chain's realised advance is the run's velocity
PROBE_VELOCITY = 4.0
#: below this many (coarse) test frames the probe's prior pull outweighs the data (a
#: 10-frame online window ran ahead at 3-4x): the velocity of :data:`VELOCITY_GRID` whose
#: chain has the lowest energy instead
MIN_PROBE_FRAMES = 48
#: candidate velocities of short chains: speed ratios 1/4 .. 4
VELOCITY_GRID = (0.25, 0.35, 0.5, 0.7, 1.0, 1.4, 2.0, 2.8, 4.0)
#: eta of the probe chain (the middle of the smoothness grid)
ETA_PROBE = 1.0
#: the expected velocity of a stretch is the coarse path's slope over this many frames either side
SLOPE_WINDOW = 5
#: the global pick compares each reference's chain by its normalised cost averaged over
#: this many test frames centred on the frame (a sequence score, not a single frame's)
PICK_WINDOW = 17
DIRECTIONS = ("forward", "backward")
#: the frame number given to band levels outside the reference (never a hit)
OUT_OF_REFERENCE = -(10**9)


@dataclass
class ReferenceMatch:
    """One reference's chain.

    Attributes:
        frame: ``(m,)`` matched reference frame per test frame.
        z: ``(m,)`` normalised cost of the match (lower is better; comparable across
            references and datasets).
        band: the band the fine chain searched; band_cost ``(m, K)`` its raw costs.
        labels: ``(m,)`` level of the match in the band.
        eta: the fine chain's smoothness weight; eta_hits the held-out criterion's counts
            ({} if given); eta_coarse the coarse chain's weight, eta_evidence its criterion's
            log evidence per candidate ({} if given).
        velocity: overall velocity; expected ``(m-1,)`` the per-stretch expected advance.
        d_max: the hard bound on the advance per test frame.
    """

    frame: np.ndarray
    z: np.ndarray
    band: Band
    band_cost: np.ndarray
    labels: np.ndarray
    eta: float
    eta_hits: dict[float, int]
    eta_coarse: float
    eta_evidence: dict[float, float]
    velocity: float
    expected: np.ndarray
    d_max: int
    direction: str
    seconds: dict[str, float] = field(default_factory=dict)


def check_direction(direction: object) -> str:
    if direction not in DIRECTIONS:
        raise VelocityError(f"direction must be one of {', '.join(DIRECTIONS)}, got {direction!r}")
    return str(direction)


def realised_velocity(labels: np.ndarray) -> float:
    """The velocity a chain realises (levels of a flat band): the median of its slopes
    over windows of a tenth of its length.

    Used on the probe chain, which expects :data:`PROBE_VELOCITY`. Its own energy cannot
    choose a velocity: when the true advance alternates 0 and 1 (half speed), ``|d - v|``
    costs the same for every ``v`` in [0, 1], and a lower ``v`` only makes standing still
    cheaper, so "the velocity with the lowest chain energy" went to 0.25 on both
    half-speed Gardens Point walks. A chain that stands still is a cheap fixed point
    wherever frames are ambiguous, so the probe comes from the other side: a chain that
    expects the fastest run is held back to the run's true slope by the data and by the
    reference's end, which it cannot pass (so it needs a chain of
    :data:`MIN_PROBE_FRAMES` or more: on a 10-frame window the prior's pull wins). The median
    of windowed slopes, not the end-to-end slope, because where the test run ends before
    the reference the probe runs ahead over the last frames (2.51 for a true 2 on a
    synthetic route; the median gave 2.00, and within 0.05 of the true speed on every
    steadily re-timed Gardens Point walk).
    """
    labels = np.asarray(labels, dtype=np.float64)
    m = len(labels)
    if m < 2:
        return 1.0
    w = max(1, m // 10)
    return float(median((labels[w:] - labels[:-w]) / w))


def sequence_score(z: np.ndarray, window: int = PICK_WINDOW) -> np.ndarray:
    """``(N, m)`` per-frame normalised costs -> each chain's mean over ``window`` frames.

    Which reference to trust at a frame is a question about the chains, not the frame: a
    reference whose chain is right has low costs all along the stretch, one that lost
    its way has a single cheap frame at best (a night frame's nearest day frame is
    cheap by chance as often as not). Measured on the re-timed Gardens Point walks (10
    cases, chains otherwise as then): the share right within +-2 frames was 0.906
    picking by the frame's own cost, 0.926 over 9 frames, 0.936 over 17, 0.937 over 33;
    either reference right, 0.975, is the ceiling. Frames matched outside their
    reference (``inf``) stay ``inf``; the mean is over the window's finite frames.
    """
    z = np.asarray(z, dtype=np.float64)
    finite = np.isfinite(z)
    half = window // 2
    N, m = z.shape
    csum = np.concatenate([np.zeros((N, 1)), np.cumsum(np.where(finite, z, 0.0), axis=1)], axis=1)
    ccount = np.concatenate([np.zeros((N, 1)), np.cumsum(finite, axis=1)], axis=1)
    lo = np.clip(np.arange(m) - half, 0, m)
    hi = np.clip(np.arange(m) + half + 1, 0, m)
    total, count = csum[:, hi] - csum[:, lo], ccount[:, hi] - ccount[:, lo]
    return np.where(finite, total / np.maximum(count, 1), np.inf)


def common_half_width(m: int, ref_lengths: Sequence[int]) -> int:
    """One band half-width for every reference (so their volumes stack): 3 coarse blocks."""
    return max(MIN_HALF_WIDTH, 3 * max(choose_stride(m, n) for n in ref_lengths))


def twin_seconds(m: int, ref_lengths: Sequence[int]) -> float:
    """Roughly what the numpy twins of the compiled kernels take to align ``m`` test frames
    to references of ``ref_lengths`` frames: the coarse pass's chains (probe,
    ``MU_ROUNDS`` rounds of the eta grid, the path) and the fine pass's (the eta grid's
    folds, the final chain); the products are BLAS either way. For
    :func:`aligner.jit.wanted`: whether to load numba at all."""
    half = common_half_width(m, ref_lengths)
    total = 0.0
    for n in ref_lengths:
        stride = choose_stride(m, n)
        M, Nc = -(-m // stride), -(-n // stride)
        total += (2 + MU_ROUNDS) * velocity_twin_seconds(len(ETA_GRID), M, Nc, COARSE_STEP + 1)
        total += (len(ETA_GRID) + 1) * velocity_twin_seconds(1, m, 2 * half + 1, 8)
    return total


def match_reference(
    test_unit: np.ndarray,
    ref_unit: np.ndarray,
    *,
    eta: float | str = "auto",
    k_max: int | str = "auto",
    half_width: int | None = None,
    velocity: float | None = None,
    d_max: int | None = None,
    direction: str = "forward",
    solver: str = "dp",
) -> ReferenceMatch:
    """The velocity-prior chain of one reference (module docstring); unit-length rows in."""
    t0 = time.perf_counter()
    n, m = len(ref_unit), len(test_unit)
    ref = ref_unit[::-1] if direction == "backward" else ref_unit
    cc = coarse_costs(test_unit, ref)
    M, Nc = cc.z.shape
    u = cc.z - cc.z.min()
    flat = np.zeros(M, dtype=np.int64)  # the coarse "band" is the whole reference: level = block
    if velocity is None and M >= MIN_PROBE_FRAMES:
        v_all = realised_velocity(chain_dp(u, flat, PROBE_VELOCITY, ETA_PROBE, COARSE_STEP).labels[0])
    elif velocity is None:
        VG = np.asarray(VELOCITY_GRID)
        probe = chain_dp(np.broadcast_to(u, (len(VG), M, Nc)), flat, np.broadcast_to(VG[:, None], (len(VG), max(M - 1, 0))),
                         ETA_PROBE, COARSE_STEP)
        v_all = float(VG[int(np.argmin(probe.value))])
    else:
        v_all = float(velocity)
    evidence: dict[float, float] = {}
    if eta == "auto":
        eta_c, evidence = evidence_eta(cc.z, np.arange(COARSE_STEP + 1), v_all, lambda lam: chain_dp(
            np.broadcast_to(u, (len(lam), M, Nc)), flat, v_all, lam, COARSE_STEP))
    else:
        eta_c = float(eta)
    path = chain_dp(u, flat, v_all, eta_c, COARSE_STEP).labels[0]
    t1 = time.perf_counter()
    coarse_band = band_from_path(path, cc.stride, m, n, half_width)
    band = coarse_band if k_max == "auto" else diagonal_band(m, int(k_max))
    frames = band.frames()
    inside = (frames >= 0) & (frames < n)
    if cc.cosine is not None:  # the whole matrix is there: the band is read from it (same bits)
        bc = band_from_cosines(cc.cosine, 0, band.centre, band.half_width, n)
    else:
        bc = band_cost(test_unit, ref, band.centre, band.half_width)
    z = cc.normalise(bc, frames, inside)
    expected = expected_velocity(coarse_band.centre, max(SLOPE_WINDOW, 2 * cc.stride))
    steps = np.diff(band.centre)
    if d_max is None:
        d_max = max(4, int(math.ceil(2 * float(expected.max(initial=0.0)))) + 2, int(steps.max(initial=0)))
    # A diagonal band (integer k_max) must still contain a feasible path: the bounds allow
    # the band's own slope (1) whatever the prior says.
    d_min = min(0, int(steps.min(initial=0)))
    unary = z - z.min()
    hits: dict[float, int] = {}
    if eta == "auto":
        eta_v, hits = select_eta(unary, np.where(inside, frames, OUT_OF_REFERENCE), lambda U, E: chain_dp(
            U, band.centre, expected, E, int(d_max), d_min).labels)
    else:
        eta_v = float(eta)
    if solver in ("auto", "dp"):
        labels = chain_dp(unary, band.centre, expected, eta_v, int(d_max), d_min).labels[0]
    else:
        from .velocity_network import build_velocity_graph, solve_velocity_graph

        graph = build_velocity_graph(unary, band.centre, expected, eta_v, int(d_max), d_min)
        labels = solve_velocity_graph(graph, solver)[0][0]
    rows = np.arange(m)
    frame = frames[rows, labels]
    zm = z[rows, labels]
    out_frame = n - 1 - frame if direction == "backward" else frame
    return ReferenceMatch(
        frame=np.where(inside[rows, labels], out_frame, -1),
        z=np.where(inside[rows, labels], zm, np.inf),
        band=band,
        band_cost=bc,
        labels=labels,
        eta=eta_v,
        eta_hits=hits,
        eta_coarse=eta_c,
        eta_evidence=evidence,
        velocity=v_all,
        expected=expected,
        d_max=int(d_max),
        direction=direction,
        seconds={"coarse": t1 - t0, "fine": time.perf_counter() - t1},
    )


def align_velocity(
    test_desc: np.ndarray,
    ref_descs: Sequence[np.ndarray],
    *,
    eta: float | str = "auto",
    k_max: int | str = "auto",
    solver: str = "auto",
    velocity: float | None = None,
    direction: str = "forward",
    progress: bool = False,
    threads: int | None = None,
) -> Any:
    """The velocity formulation for ready descriptors -> :class:`aligner.align.Alignment`.

    ``threads``: references matched at once (default: one per core, see
    :func:`aligner.sequences.frame_threads`); the results do not depend on it."""
    from .align import Alignment

    t0 = time.perf_counter()
    test = unit_rows(test_desc)
    refs = [unit_rows(r) for r in ref_descs]
    m = len(test)
    half = common_half_width(m, [len(r) for r in refs])
    if k_max != "auto":
        half = int(k_max)
    # References on threads: they are independent, and numpy (and the compiled kernels,
    # nogil) release the GIL for most of the work; results in reference order, each as one
    # thread alone computes it (so the same bits whatever the thread count)
    ms = list(map_in_threads(
        lambda r: match_reference(test, r, eta=eta, k_max=k_max, half_width=half if k_max == "auto" else None,
                                  velocity=velocity, direction=direction, solver=solver),
        refs, frame_threads(threads)))
    frame = np.stack([x.frame for x in ms])
    z = sequence_score(np.stack([x.z for x in ms]))
    order = np.argsort(z.T, axis=1, kind="stable")  # (m, N) best first: lowest sequence score
    ranked_z = np.take_along_axis(z.T, order, axis=1)
    ranked_frame = np.take_along_axis(frame.T, order, axis=1)
    ranked_ref = np.where(np.isfinite(ranked_z), order, -1)
    shift = np.where(frame >= 0, frame - np.arange(m)[None, :], 0)
    info: dict[str, Any] = {
        "formulation": "velocity",
        "k_max": k_max if k_max == "auto" else int(k_max),
        "band_half_width": int(half),
        "eta": eta if eta == "auto" else float(eta),
        "eta_per_reference": [x.eta for x in ms],
        "eta_hits": [{str(k): v for k, v in x.eta_hits.items()} for x in ms],
        "eta_coarse_per_reference": [x.eta_coarse for x in ms],
        "eta_evidence": [{str(k): round(v, 3) for k, v in x.eta_evidence.items()} for x in ms],
        "velocity_per_reference": [x.velocity for x in ms],
        "d_max_per_reference": [x.d_max for x in ms],
        "coarse_stride_per_reference": [x.band.stride for x in ms],
        "direction": direction,
        "couple_references": False,
        "solver": "dp" if solver in ("auto", "dp") else solver,
        # the passes' times summed over the references, which run on threads: their sum can
        # exceed the wall time of "align"
        "seconds": {"coarse_summed": sum(x.seconds["coarse"] for x in ms),
                    "fine_summed": sum(x.seconds["fine"] for x in ms), "align": time.perf_counter() - t0},
    }
    return Alignment(
        method="maxflow",
        best_ref=ranked_ref[:, 0].copy(),
        best_frame=np.where(ranked_ref[:, 0] >= 0, ranked_frame[:, 0], -1),
        score=ranked_z[:, 0].copy(),
        local_frame=frame,
        local_cost=z,
        ranked_ref=ranked_ref,
        ranked_frame=np.where(ranked_ref >= 0, ranked_frame, -1),
        info=info,
        cost=np.stack([x.band_cost for x in ms]),
        shift=shift,
        source_side=None,
        cuts_per_column=np.ones(frame.shape, dtype=np.int64),
        flow_value=float("nan"),
        k_max=int(half),
        eta=float(median(np.array([x.eta for x in ms]))),
        formulation="velocity",
        solver=info["solver"],
        ref_lengths=tuple(len(r) for r in refs),
        band_centre=np.stack([x.band.centre for x in ms]),
    )
