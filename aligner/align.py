"""The aligner's front door: ``align(test, references)`` -> :class:`Alignment`.

One pipeline step per module: sequences -> descriptors -> :mod:`~aligner.costs` ->
:mod:`~aligner.network` -> :mod:`~aligner.solvers` -> :mod:`~aligner.surface`. This
module validates everything first (a ``ValueError`` naming the bad input, before any
work; what each input is: :mod:`~aligner.inputs`), then runs the steps and times each.

``align_costs(cost)`` is the same pipeline from a cost volume on (ablations, tests).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence, Union

import numpy as np

from . import lazy
from .costs import CostError, check_k_max, cost_volume
from .descriptors import get_extractor
from .inputs import AlignError, Input
from .inputs import classify as classify_input
from .matches import Matches
from .network import FORMULATIONS, NetworkError, build_network, check_eta, check_formulation, check_memory
from .sequences import ImageSequence, SequenceError, frame_threads, image_size, load_sequence, map_in_threads, working_size
from .solvers import SOLVERS, check_solver, resolve_solver, solve
from .surface import read_surface, surface_from_levels
from .velocity import VelocityError
from .windows import WindowError

#: formulations align() takes: the default (one exact search over the whole matrix), the
#: previous round's velocity chain, and the paper's two graphs
ALIGN_FORMULATIONS = ("global", "velocity") + FORMULATIONS
#: the descriptor every command uses by default (chosen on the suite's tuning half:
#: :mod:`aligner.global_align`)
DEFAULT_DESCRIPTOR = "hog"

#: Named configurations (hloc style); ``align(..., **confs["exact"])`` etc.
confs: dict[str, dict[str, Any]] = {
    # The default: sequence costs over the whole matrix, one exact search with no-match states.
    "global": {"k_max": None, "eta": None, "formulation": "global", "solver": "auto", "descriptor": DEFAULT_DESCRIPTOR},
    # The previous round's default: no tuning (coarse-to-fine band, normalised costs, velocity prior, eta from the data).
    "velocity": {"k_max": "auto", "eta": "auto", "formulation": "velocity", "solver": "auto", "descriptor": "hog"},
    # The paper: its directed graph, eta = 0.01, its HOG (50-bin cells, ~32 cells across).
    "paper": {"k_max": None, "eta": 0.01, "formulation": "paper", "solver": "auto", "descriptor": "hog-paper"},
    # Beyond the paper: one cut per column, the global optimum of a labelling energy.
    "exact": {"k_max": None, "eta": 0.01, "formulation": "exact", "solver": "auto", "descriptor": "hog"},
}
#: frame width images are resized to when no size is given (height keeps the test's aspect)
DEFAULT_WIDTH = 320
#: show progress bars for folders / stacks at least this long
PROGRESS_MIN_FRAMES = 100

SequenceLike = Union[str, Path, np.ndarray, ImageSequence, Sequence[np.ndarray]]


@dataclass
class Alignment(Matches):
    """The max-flow alignment of one test sequence to N references.

    Besides the :class:`~aligner.matches.Matches` arrays (``method="maxflow"``):

    Attributes:
        cost: ``(N, m, K)`` the cost volume.
        shift: ``(N, m)`` int, chosen ``k*`` per column (``local_frame = j + k*``).
        source_side: ``(N, m, K)`` bool, the min cut (None when k_max = 0: no graph).
        cuts_per_column: ``(N, m)`` int, cut shift edges per column (> 1 only in the
            paper graph).
        flow_value: the max-flow value (= min-cut capacity; inf when k_max = 0, where
            every column is a single node tied to both terminals).
        k_max, eta, formulation, solver: the parameters (``solver`` as actually run).
        ref_lengths: frames per reference.
        test_names, ref_names: frame names (files) of the test and of every reference.
        sources: where the test and the references came from.
    """

    cost: np.ndarray | None = None
    shift: np.ndarray | None = None
    source_side: np.ndarray | None = None
    cuts_per_column: np.ndarray | None = None
    flow_value: float = float("nan")
    k_max: int = 0
    eta: float = 0.01
    formulation: str = "paper"
    solver: str = "auto"
    ref_lengths: tuple[int, ...] = ()
    test_names: tuple[str, ...] = ()
    ref_names: tuple[tuple[str, ...], ...] = ()
    sources: tuple[str, ...] = field(default=())
    band_centre: np.ndarray | None = None

    @property
    def double_cut_columns(self) -> int:
        """Columns whose shift edges were cut more than once."""
        return int((self.cuts_per_column > 1).sum()) if self.cuts_per_column is not None else 0


def _check_velocity_args(eta: Any, k_max: Any, solver: str, couple: Any, velocity: Any, direction: Any) -> tuple[Any, Any]:
    """Validate the velocity formulation's arguments (before any work)."""
    from .velocity_align import check_direction

    eta = "auto" if eta is None else eta
    if eta != "auto":
        try:
            eta = check_eta(eta)
        except ValueError as e:
            raise AlignError(str(e)) from None
        if not np.isfinite(eta):
            raise AlignError("eta must be finite for formulation='velocity' (use 'auto' or a number)")
    k_max = "auto" if k_max is None else k_max
    if isinstance(k_max, str) and k_max != "auto":
        raise AlignError(f"k_max must be 'auto' or a non-negative integer, got {k_max!r}")
    if solver not in ("auto", "dp", "maxflow", "networkx"):
        raise AlignError(f"solver {solver!r} does not solve formulation='velocity'; use auto, dp, maxflow or networkx")
    if couple is not None and couple is not False:
        raise AlignError("formulation='velocity' aligns references independently (couple_references must be None or False)")
    if velocity is not None:
        if isinstance(velocity, bool) or not isinstance(velocity, (int, float, np.integer, np.floating)) or not (0 < float(velocity) < 100):
            raise AlignError(f"velocity must be a number in (0, 100) reference frames per test frame, got {velocity!r}")
    try:
        check_direction(direction)
    except ValueError as e:
        raise AlignError(str(e)) from None
    return eta, k_max


def _check_cost_volume(cost: object) -> np.ndarray:
    c = np.asarray(cost, dtype=np.float64)
    if c.ndim != 3 or 0 in c.shape:
        raise AlignError(f"cost volume must be a non-empty (N, m, K) array, got shape {c.shape}")
    if c.shape[2] % 2 == 0:
        raise AlignError(f"cost volume has K = {c.shape[2]} levels; K must be 2 k_max + 1 (odd)")
    if not np.isfinite(c).all():
        raise AlignError("cost volume has NaN or infinite entries")
    if (c < 0).any():
        raise AlignError(f"cost volume has negative entries (min {c.min()})")
    return c


def align_costs(
    cost: np.ndarray,
    *,
    eta: float = 0.01,
    formulation: str = "paper",
    solver: str = "auto",
    ref_lengths: Sequence[int] | None = None,
    couple_references: bool = True,
) -> Alignment:
    """Network -> min cut -> surface for a ready ``(N, m, 2 k_max + 1)`` cost volume.

    Args:
        cost: ``C[i, j, k + k_max]``, finite and >= 0.
        eta: occlusion weight in ``[0, inf]``.
        formulation: "paper" or "exact".
        solver: one of :data:`aligner.solvers.SOLVERS`.
        ref_lengths: frames per reference, to mark matches outside them (default m each).
        couple_references: the paper's occlusion edges between references (True), or
            none (False: each reference aligned on its own, the global pick unchanged).
            Uncoupled, the min cut splits into one chain per reference, so "auto" and
            "dp" solve each exactly by dynamic programming.
    """
    eta = check_eta(eta)
    formulation = check_formulation(formulation)
    check_solver(solver)
    if not isinstance(couple_references, (bool, np.bool_)):
        raise AlignError(f"couple_references must be True or False, got {couple_references!r}")
    c = _check_cost_volume(cost)
    N, m, K = c.shape
    if ref_lengths is not None:
        ref_lengths = [int(v) for v in ref_lengths]
        if len(ref_lengths) != N or min(ref_lengths) < 1:
            raise AlignError(f"ref_lengths must be {N} positive lengths, got {ref_lengths}")
    chains = 1 if (not couple_references and solver in ("auto", "dp")) else N
    concrete = resolve_solver(solver, chains, K) if K > 1 else "none"
    k_max = (K - 1) // 2
    lengths = tuple(ref_lengths) if ref_lengths is not None else (m,) * N
    t0 = time.perf_counter()
    if K == 1:
        # One node per column tied to both terminals: nothing to cut, k* = 0, and the
        # max flow is unbounded.
        source_side, flow_value, cut_info = None, float("inf"), {}
        t_net = t_solve_build = t_solve = 0.0
        t1 = time.perf_counter()
        surf = surface_from_levels(c, np.zeros((N, m), dtype=np.int64), lengths)
    else:
        if chains == 1 and N > 1:
            # Uncoupled: no edge joins two references, so the min cut is one per reference.
            nets = [build_network(c[i : i + 1], eta, formulation) for i in range(N)]
            t_net = time.perf_counter() - t0
            cuts = [solve(net, concrete) for net in nets]
            concrete = "+".join(sorted({cut.solver for cut in cuts}))
            source_side = np.concatenate([cut.source_side for cut in cuts])
            flow_value = float(sum(cut.flow_value for cut in cuts))
            cut_info = {"per_reference": [cut.info for cut in cuts]} if any(cut.info for cut in cuts) else {}
            t_solve_build = sum(cut.build_seconds for cut in cuts)
            t_solve = sum(cut.solve_seconds for cut in cuts)
        else:
            net = build_network(c, eta, formulation, couple_references)
            t_net = time.perf_counter() - t0
            cut = solve(net, concrete)
            concrete = cut.solver
            source_side, flow_value, cut_info = cut.source_side, cut.flow_value, cut.info
            t_solve_build, t_solve = cut.build_seconds, cut.solve_seconds
        t1 = time.perf_counter()
        surf = read_surface(c, source_side, lengths)
    t2 = time.perf_counter()
    info: dict[str, Any] = {
        "k_max": k_max,
        "eta": eta,
        "formulation": formulation,
        "couple_references": bool(couple_references),
        "solver": concrete,
        "flow_value": flow_value,
        "double_cut_columns": int((surf.cuts_per_column > 1).sum()),
        "seconds": {"build": t_net + t_solve_build, "solve": t_solve, "surface": t2 - t1},
        **({"solver_info": cut_info} if cut_info else {}),
    }
    return Alignment(
        method="maxflow",
        best_ref=surf.best_ref,
        best_frame=surf.best_frame,
        score=surf.score,
        local_frame=surf.local_frame,
        local_cost=surf.local_cost,
        ranked_ref=surf.ranked_ref,
        ranked_frame=surf.ranked_frame,
        info=info,
        cost=c,
        shift=surf.shift,
        source_side=source_side,
        cuts_per_column=surf.cuts_per_column,
        flow_value=flow_value,
        k_max=k_max,
        eta=eta,
        formulation=formulation,
        solver=concrete,
        ref_lengths=lengths,
    )


# --------------------------------------------------------------------------- loading and describing


def _load(inp: Input, size: tuple[int, int]) -> ImageSequence:
    try:
        return load_sequence(inp.value, size=size, progress=inp.length >= PROGRESS_MIN_FRAMES)
    except SequenceError as e:
        raise AlignError(f"{inp.name}: {e}") from None


def _describe(seq: ImageSequence, extractor: Any, label: str, chunk: int = 256) -> np.ndarray:
    n = len(seq)
    threads = frame_threads() if getattr(extractor, "per_frame", False) else 1
    if threads > 1:  # a few chunks per thread, so that the threads finish together
        chunk = min(chunk, max(8, -(-n // (4 * threads))))
    starts = range(0, n, chunk)
    bar = lazy.module("tqdm").tqdm(total=len(starts), desc=f"descriptors {label}", unit="chunk", leave=False,
               disable=None if n >= PROGRESS_MIN_FRAMES else True)
    parts = []
    with bar:
        for d in map_in_threads(lambda s: extractor(seq.images[s : s + chunk]), starts, threads):
            parts.append(d)
            bar.update()
    return np.concatenate(parts)


def align(
    test: SequenceLike,
    references: Sequence[SequenceLike],
    *,
    k_max: int | str | None = None,
    eta: float | str | None = None,
    formulation: str = "global",
    solver: str = "auto",
    descriptor: str = DEFAULT_DESCRIPTOR,
    descriptor_conf: dict[str, Any] | None = None,
    size: tuple[int, int] | None = None,
    couple_references: bool | None = None,
    velocity: float | None = None,
    direction: str = "forward",
) -> Alignment:
    """Align a test sequence to N reference sequences.

    With no tuning argument this is the tuning-free path (``formulation="velocity"``,
    :mod:`aligner.velocity_align`): a coarse pass over every whole reference, a band
    around its path (``k_max="auto"``), costs normalised per reference, a prior on the
    matched frame's advance relative to the run's own velocity, ``eta="auto"`` chosen from
    the data (:mod:`aligner.smoothness`), each reference solved exactly and fused by its
    chain's normalised cost over a stretch (:func:`aligner.velocity_align.sequence_score`).
    ``formulation="paper"`` (or ``"exact"``) is the paper's max-flow network
    (eqs. 2-5); ``align(..., formulation="paper", eta=0.01, k_max=5)`` reproduces it.

    Args:
        test, references: each a folder of images, an :class:`ImageSequence`, an
            ``(n, H, W)`` (or ``(n, H, W, 3)``) uint8 stack — described with
            ``descriptor`` — or an ``(n, D)`` float array of ready descriptors. All
            inputs must be of one kind (all images or all descriptors).
        k_max: "auto" (velocity default: the coarse-to-fine band) or the largest shift
            around the diagonal (paper/exact default: half the shortest reference, the
            paper's rule).
        eta: smoothness weight: "auto" (velocity default) or a number in normalised cost
            units (velocity) / the occlusion weight (paper/exact default 0.01).
        formulation: "velocity" (default), "paper" (the directed graph as written) or
            "exact" (one cut per column).
        solver: "auto", "maxflow", "networkx", "scipy", "dp" (velocity: "auto"/"dp" run
            the exact chain DP, "maxflow"/"networkx" the equivalent min-cut graph).
        couple_references: paper/exact only: keep the paper's occlusion edges between
            references (default True); False aligns every reference on its own. The
            velocity formulation always aligns references independently.
        velocity: velocity only: the overall velocity (reference frames per test frame)
            instead of estimating it.
        direction: velocity only: "forward" or "backward" (a reference driven the other way).
        descriptor, descriptor_conf: the extractor (see :mod:`aligner.descriptors`).
        size: ``(width, height)`` all frames are resized to (default: the test's native
            size, shrunk to 320 wide if wider; never enlarged).

    Raises:
        AlignError (a ValueError): any bad input, named, before any work is done.
    """
    if formulation not in ALIGN_FORMULATIONS:
        raise AlignError(f"unknown formulation {formulation!r}; choose from {', '.join(ALIGN_FORMULATIONS)}")
    velocity_path = formulation == "velocity"
    global_path = formulation == "global"
    check_solver(solver)
    if global_path:
        # nothing to tune: no band, no shift, no smoothness weight
        for name, value, unset in (("k_max", k_max, None), ("eta", eta, None), ("velocity", velocity, None),
                                   ("direction", direction, "forward")):
            if value != unset:
                raise AlignError(f"{name} does not apply to formulation='global' (it has no {name}); "
                                 "use formulation='velocity', 'paper' or 'exact' for it")
        if solver not in ("auto", "dp"):
            raise AlignError(f"solver {solver!r} does not solve formulation='global'; it is one exact dynamic program (auto or dp)")
        if couple_references is not None and couple_references is not True:
            raise AlignError("formulation='global' searches every reference at once (couple_references must be None or True)")
    elif velocity_path:
        eta, k_max = _check_velocity_args(eta, k_max, solver, couple_references, velocity, direction)
    else:
        if velocity is not None or direction != "forward":
            raise AlignError(f"velocity and direction apply to formulation='velocity' only, not {formulation!r}")
        if eta == "auto" or k_max == "auto":
            raise AlignError(f"eta='auto' and k_max='auto' need formulation='velocity'; {formulation!r} takes numbers")
        eta = check_eta(0.01 if eta is None else eta)
        formulation = check_formulation(formulation)
        couple_references = True if couple_references is None else couple_references
    check_solver(solver)
    if isinstance(references, (str, Path, np.ndarray, ImageSequence)):
        raise AlignError("references must be a list of sequences (e.g. [ref_dir]), got a single sequence")
    refs_in = list(references)
    if not refs_in:
        raise AlignError("references: no reference sequences given")
    if not velocity_path and not global_path:
        if not isinstance(couple_references, (bool, np.bool_)):
            raise AlignError(f"couple_references must be True or False, got {couple_references!r}")
        resolve_solver(solver, 1 if not couple_references and solver in ("auto", "dp") else len(refs_in))
    inputs = [classify_input(test, "test")] + [classify_input(r, f"reference {i}") for i, r in enumerate(refs_in)]
    kinds = {"descriptors" if i.kind == "descriptors" else "images" for i in inputs}
    if len(kinds) > 1:
        raise AlignError("inputs mix descriptors and images: give all as (n, D) descriptors or all as images")
    if k_max is None and not global_path:
        k_max = min(i.length for i in inputs[1:]) // 2
    # (the global path takes any size: above global_align.MAX_CELLS cells its beam search runs)
    if not global_path and k_max != "auto":
        try:
            k_max = check_k_max(k_max)
        except CostError as e:
            raise AlignError(str(e)) from None
    as_descriptors = kinds == {"descriptors"}
    extractor = None
    if as_descriptors:
        dims = {i.value.shape[1] for i in inputs}
        if len(dims) > 1:
            lens = ", ".join(f"{i.name}: {i.value.shape[1]}" for i in inputs)
            raise AlignError(f"descriptor lengths differ ({lens})")
    else:
        extractor = get_extractor(descriptor, descriptor_conf)
        if getattr(extractor, "binary", False):
            raise AlignError(
                f"descriptor {descriptor!r} is binary (Hamming distance); the max-flow cost is cosine (eq. 1)"
            )
        if size is None:
            try:
                w, h = image_size(inputs[0].value)
            except SequenceError as e:
                raise AlignError(f"test: {e}") from None
            size = working_size(w, h, max_width=DEFAULT_WIDTH)
        else:
            if len(size) != 2 or any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0 for v in size):
                raise AlignError(f"size must be (width, height) with positive integers, got {size!r}")
            size = (int(size[0]), int(size[1]))

    if not velocity_path and not global_path:
        # The memory the network will take, known from the sizes alone: an impossible
        # size fails here, before a frame is read, not as a killed process later.
        N, K = len(refs_in), 2 * k_max + 1
        chains = 1 if not couple_references and solver in ("auto", "dp") else N
        try:
            check_memory((N, inputs[0].length, K), formulation, resolve_solver(solver, chains, K), bool(couple_references))
        except NetworkError as e:
            raise AlignError(str(e)) from None

    # ---- work starts here
    t0 = time.perf_counter()
    seconds: dict[str, float] = {}
    if as_descriptors:
        descs = [i.value for i in inputs]
        names = [tuple(f"frame_{k:06d}" for k in range(i.length)) for i in inputs]
    else:
        seqs = [_load(i, size) for i in inputs]
        seconds["load"] = time.perf_counter() - t0
        t = time.perf_counter()
        descs = [_describe(s, extractor, i.name) for s, i in zip(seqs, inputs)]
        seconds["descriptors"] = time.perf_counter() - t
        names = [s.names for s in seqs]
    t = time.perf_counter()
    if global_path:
        from .global_align import align_global
        from .sequence_costs import SequenceCostError

        try:
            result = align_global(descs[0], descs[1:])
        except SequenceCostError as e:
            raise AlignError(str(e)) from None
    elif velocity_path:
        try:
            from .velocity_align import align_velocity

            result = align_velocity(descs[0], descs[1:], eta=eta, k_max=k_max, solver=solver, velocity=velocity, direction=direction)
        except (VelocityError, WindowError) as e:
            raise AlignError(str(e)) from None
    else:
        try:
            cost = cost_volume(descs[0], descs[1:], k_max)
        except CostError as e:
            raise AlignError(str(e)) from None
        seconds["cost_volume"] = time.perf_counter() - t
        result = align_costs(cost, eta=eta, formulation=formulation, solver=solver,
                             ref_lengths=[len(d) for d in descs[1:]], couple_references=couple_references)
    if not global_path:
        # recall@K: the paper's graphs and the velocity chain pick one frame per reference;
        # their candidates after the pick are the band's best frames, then the reference's
        # (:func:`aligner.candidates.band_then_reference`)
        from .candidates import band_then_reference

        t = time.perf_counter()
        result.ranked_ref, result.ranked_frame = band_then_reference(
            descs[0], descs[1:], result.best_ref, result.best_frame, result.band_centre, (result.cost.shape[2] - 1) // 2)
        result.info["seconds"]["candidates"] = time.perf_counter() - t
    result.info["seconds"] = {**seconds, **result.info["seconds"], "total": time.perf_counter() - t0}
    result.info["descriptor"] = None if as_descriptors else descriptor
    result.info["descriptor_conf"] = None if as_descriptors else dict(extractor.conf)
    result.info["size"] = None if as_descriptors else list(size)
    result.info["descriptor_length"] = int(descs[0].shape[1])
    result.test_names = tuple(names[0])
    result.ref_names = tuple(tuple(n) for n in names[1:])
    result.sources = tuple(
        str(i.value) if i.kind == "folder" else (i.value.source if isinstance(i.value, ImageSequence) else "<array>")
        for i in inputs
    )
    return result


__all__ = ["Alignment", "AlignError", "align", "align_costs", "confs", "FORMULATIONS", "SOLVERS"]
