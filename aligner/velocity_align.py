"""The tuning-free alignment: coarse pass, band, normalised costs, velocity prior, exact DP.

``formulation="velocity"`` of :func:`aligner.align` runs this for every reference:

1. **Coarse pass** (:mod:`aligner.windows`): the whole reference, subsampled so the
   problem is about 400 frames on a side; costs contrast-normalised along rows and
   columns. The run's overall velocity (reference frames per test frame) is the one of
   :data:`VELOCITY_GRID` whose velocity-prior chain has the lowest energy at
   :data:`ETA_PROBE`; ``eta="auto"`` is then chosen by :func:`aligner.smoothness.select_eta`,
   and the coarse chain solved with both.
2. **Band** (``k_max="auto"``): around the coarse path, so no frame is out of reach and
   the cost grows with the band; an integer ``k_max`` gives the paper's window around
   the diagonal instead.
3. **Fine chain** in the band: the normalised costs (coarse statistics of each frame's
   row and column block) and the velocity prior with the expected velocity *per
   stretch* — the coarse path's local slope — solved exactly by
   :func:`aligner.velocity.chain_dp`.

References are aligned independently (each chain exact) and fused in the global pick,
which compares *normalised* costs, so every order of the references gives the same
matches. The paper couples references by tying equal shifts; references move at their
own speeds, so equal shifts are wrong for them (docs/RESULTS.md measures both).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .costs import band_cost
from .smoothness import select_eta
from .velocity import VelocityError, chain_dp, expected_velocity
from .windows import COARSE_STEP, MIN_HALF_WIDTH, Band, band_from_path, choose_stride, coarse_costs, diagonal_band, unit_rows

#: candidate overall velocities (reference frames per test frame): speed ratios 1/4 .. 4
VELOCITY_GRID = (0.25, 0.35, 0.5, 0.7, 1.0, 1.4, 2.0, 2.8, 4.0)
#: eta at which the overall velocity is chosen (the middle of the smoothness grid)
ETA_PROBE = 1.0
#: the expected velocity of a stretch is the coarse path's slope over this many frames either side
SLOPE_WINDOW = 5
DIRECTIONS = ("forward", "backward")


@dataclass
class ReferenceMatch:
    """One reference's chain.

    Attributes:
        frame: ``(m,)`` matched reference frame per test frame.
        z: ``(m,)`` normalised cost of the match (lower is better; comparable across
            references and datasets).
        band: the band the fine chain searched; band_cost ``(m, K)`` its raw costs.
        labels: ``(m,)`` level of the match in the band.
        eta: the smoothness weight used; eta_hits the auto criterion's counts ({} if given).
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
    velocity: float
    expected: np.ndarray
    d_max: int
    direction: str
    seconds: dict[str, float] = field(default_factory=dict)


def check_direction(direction: object) -> str:
    if direction not in DIRECTIONS:
        raise VelocityError(f"direction must be one of {', '.join(DIRECTIONS)}, got {direction!r}")
    return str(direction)


def common_half_width(m: int, ref_lengths: Sequence[int]) -> int:
    """One band half-width for every reference (so their volumes stack): 3 coarse blocks."""
    return max(MIN_HALF_WIDTH, 3 * max(choose_stride(m, n) for n in ref_lengths))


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
    if velocity is None:
        VG = np.asarray(VELOCITY_GRID)
        probe = chain_dp(np.broadcast_to(u, (len(VG), M, Nc)), flat, np.broadcast_to(VG[:, None], (len(VG), max(M - 1, 0))), ETA_PROBE, COARSE_STEP)
        v_all = float(VG[int(np.argmin(probe.value))])
    else:
        v_all = float(velocity)
    hits: dict[float, int] = {}
    if eta == "auto":
        blocks = np.broadcast_to(np.arange(Nc), (M, Nc))
        eta_v, hits = select_eta(u, blocks, lambda U, E: chain_dp(U, flat, v_all, E, COARSE_STEP).labels)
    else:
        eta_v = float(eta)
    path = chain_dp(u, flat, v_all, eta_v, COARSE_STEP).labels[0]
    t1 = time.perf_counter()
    coarse_band = band_from_path(path, cc.stride, m, n, half_width)
    band = coarse_band if k_max == "auto" else diagonal_band(m, int(k_max))
    frames = band.frames()
    inside = (frames >= 0) & (frames < n)
    bc = band_cost(test_unit, ref, band.centre, band.half_width)
    z = cc.normalise(bc, frames, inside)
    expected = expected_velocity(coarse_band.centre, max(SLOPE_WINDOW, 2 * cc.stride))
    steps = np.diff(band.centre)
    if d_max is None:
        d_max = max(4, int(math.ceil(2 * float(expected.max(initial=0.0)))) + 2, int(steps.max(initial=0)))
    # A diagonal band (integer k_max) must still contain a feasible path: the bounds allow
    # the band's own slope (1) whatever the prior says.
    d_min = min(0, int(steps.min(initial=0)))
    if solver in ("auto", "dp"):
        labels = chain_dp(z - z.min(), band.centre, expected, eta_v, int(d_max), d_min).labels[0]
    else:
        from .velocity_network import build_velocity_graph, solve_velocity_graph

        graph = build_velocity_graph(z - z.min(), band.centre, expected, eta_v, int(d_max), d_min)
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
) -> Any:
    """The velocity formulation for ready descriptors -> :class:`aligner.align.Alignment`."""
    from .align import Alignment

    t0 = time.perf_counter()
    test = unit_rows(test_desc)
    refs = [unit_rows(r) for r in ref_descs]
    m = len(test)
    half = common_half_width(m, [len(r) for r in refs])
    if k_max != "auto":
        half = int(k_max)
    ms = [
        match_reference(test, r, eta=eta, k_max=k_max, half_width=half if k_max == "auto" else None,
                        velocity=velocity, direction=direction, solver=solver)
        for r in refs
    ]
    frame = np.stack([x.frame for x in ms])
    z = np.stack([x.z for x in ms])
    order = np.argsort(z.T, axis=1, kind="stable")  # (m, N) best first: lowest normalised cost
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
        "velocity_per_reference": [x.velocity for x in ms],
        "d_max_per_reference": [x.d_max for x in ms],
        "coarse_stride_per_reference": [x.band.stride for x in ms],
        "direction": direction,
        "couple_references": False,
        "solver": "dp" if solver in ("auto", "dp") else solver,
        "seconds": {"coarse": sum(x.seconds["coarse"] for x in ms), "fine": sum(x.seconds["fine"] for x in ms),
                    "align": time.perf_counter() - t0},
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
        eta=float(np.median([x.eta for x in ms])),
        formulation="velocity",
        solver=info["solver"],
        ref_lengths=tuple(len(r) for r in refs),
        band_centre=np.stack([x.band.centre for x in ms]),
    )
