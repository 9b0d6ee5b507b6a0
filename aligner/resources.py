"""What an alignment will cost, known from its arguments alone, checked before any work.

:func:`estimate` counts, from frame counts, the working frame size and ``k_max``, the
bytes of the frames (grey, and colour where a method needs it), of the descriptors, and
of the flow network (``N m (2 k_max + 1)`` nodes and their arcs, at the bytes per node
each solver was measured to use). :func:`check` compares the total with the limit

    min(:data:`MAX_BYTES`, :data:`MEMORY_FRACTION` x the machine's available memory)

(``$PLACEMATCH_MAX_MEMORY``, e.g. ``8G``, overrides :data:`MAX_BYTES`) and raises
:class:`ResourceError` (a ``ValueError``: exit code 2 on the command line) naming the
arguments at fault. :func:`clamp_k_max` bounds ``k_max`` by what the sequences allow:
a shift larger than ``max(m, max m_i) - 1`` puts every test frame outside every
reference, so those levels add nodes but no possible match. A ``k_max`` above
:data:`MAX_K_MAX` is refused outright as a typo (no sequence this tool can hold is
that long).

The default (``formulation="global"``) has its own count, :func:`estimate_global`: the
whole ``m x S`` matrix and the arrays around it, phase by phase, from the code's own arrays
(:func:`global_work_bytes`; within 20 % of peak RSS at three sizes,
``tests/reliability/test_memory_estimate.py``), and :func:`check_global_inputs` refuses
what cannot fit from the folders' listings and headers alone (the frame counts, one frame's
header, the ``--features`` files' ``.npy`` headers), before any frame is read.

Everything here is arithmetic on the arguments and on image headers: it decodes no image
and allocates nothing, so ``--k-max 1e9`` or ``--size 100000x100000`` is an error in
milliseconds. :func:`check_folders` counts the decoding too: frames are decoded at their
native size (read from the first frame's header) before they are resized.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from typing import Sequence

#: the largest k_max accepted at all (larger is a typo); below it k_max is clamped to the sequences
MAX_K_MAX = 1_000_000
#: documented ceiling on one command's estimated memory, whatever the machine has
MAX_BYTES = 64 * 2**30
#: share of the machine's available memory one command may plan to use
MEMORY_FRACTION = 0.8
#: peak bytes per network node, measured (align_costs on random costs, 200k-800k nodes, peak
#: RSS / nodes) and rounded up: dp ~80, PyMaxflow 380-480 (exact graph the higher), scipy ~650,
#: networkx ~4200. They include the cost volume, the cut and the surface.
BYTES_PER_NODE = {"dp": 100, "maxflow": 600, "scipy": 800, "networkx": 5000,
                  # the velocity formulation's band (issue 27: 232-291 B a node measured at 3,576 to 30,000
                  # frames, where the 100 of "dp" passed a run the kernel then killed)
                  "velocity": 300}
#: images alive per decoding thread at the native size: the decoded one and its conversion
DECODE_COPIES = 2
#: descriptor bytes per pixel of the working size (HOG: 9 float32 per 100 px; thumbnails are smaller)
DESCRIPTOR_BYTES_PER_PIXEL = 1.0


class ResourceError(ValueError):
    """A command would need more memory than allowed; the message names the arguments at fault."""


@dataclass(frozen=True)
class Estimate:
    """Bytes and network size of one alignment (or comparison)."""

    frames: int
    size: tuple[int, int]
    frame_bytes: int
    descriptor_bytes: int
    nodes: int
    arcs: int
    network_bytes: int

    @property
    def total_bytes(self) -> int:
        return self.frame_bytes + self.descriptor_bytes + self.network_bytes

    def describe_global(self) -> str:
        """For :func:`estimate_global`: ``nodes`` are the whole matrix's cells."""
        frames = (f"{self.frames:,} frames of {self.size[0]}x{self.size[1]}" if self.frame_bytes else
                  f"the ready descriptors of {self.frames:,} frames")
        search = (f"a search over {self.nodes:,} cells whose working arrays take {_gb(self.network_bytes)} at their "
                  "peak") if self.nodes else (f"the beam search (above the whole-matrix limit), whose bands and "
                                              f"results take {_gb(self.network_bytes)}")
        return f"{frames} ({_gb(self.frame_bytes + self.descriptor_bytes)} with descriptors), and {search}"

    def describe(self) -> str:
        w, h = self.size
        return (f"{self.frames} frames of {w}x{h} ({_gb(self.frame_bytes + self.descriptor_bytes)} with descriptors), "
                f"a network of {self.nodes:,} nodes and {self.arcs:,} arcs ({_gb(self.network_bytes)})")


def _gb(n: float) -> str:
    return f"{n / 2**30:.3g} GiB" if n >= 2**28 else f"{n / 2**20:.3g} MiB"


def parse_bytes(text: str) -> int:
    """``"8G"``, ``"512M"``, ``"1073741824"`` -> bytes (powers of 1024)."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([KMGT]?)(?:i?B)?\s*", str(text), re.IGNORECASE)
    if not m:
        raise ResourceError(f"PLACEMATCH_MAX_MEMORY={text!r} is not a size such as 8G or 512M")
    return int(float(m.group(1)) * _UNITS[m.group(2).upper()])


_UNITS = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (MemAvailable), or None if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def memory_limit() -> tuple[int, str]:
    """The byte limit and how it was set (for messages)."""
    env = os.environ.get("PLACEMATCH_MAX_MEMORY")
    cap, why = (parse_bytes(env), "PLACEMATCH_MAX_MEMORY") if env else (MAX_BYTES, "the limit MAX_BYTES")
    avail = available_memory()
    if avail is not None and MEMORY_FRACTION * avail < cap:
        return int(MEMORY_FRACTION * avail), f"{MEMORY_FRACTION:.0%} of the {_gb(avail)} of memory available"
    return cap, why


def useful_k_max(test_frames: int, ref_frames: Sequence[int]) -> int:
    """The largest shift that can still land inside a reference: ``max(m, max m_i) - 1``."""
    return max([int(test_frames), *(int(n) for n in ref_frames)]) - 1


def clamp_k_max(k_max: int, test_frames: int, ref_frames: Sequence[int], name: str = "k_max") -> tuple[int, str | None]:
    """``k_max`` bounded by :func:`useful_k_max`, and a note when it was lowered.

    Raises:
        ResourceError: ``k_max`` above :data:`MAX_K_MAX`.
    """
    k_max = int(k_max)
    if k_max > MAX_K_MAX:
        raise ResourceError(f"{name} {k_max} is beyond any sequence this tool can hold (at most {MAX_K_MAX:,}); "
                            f"the sequences here allow at most {useful_k_max(test_frames, ref_frames)}")
    top = useful_k_max(test_frames, ref_frames)
    if k_max > top:
        return top, (f"note: {name} {k_max} lowered to {top}: a larger shift puts test frame j beyond every "
                     f"reference ({test_frames} test frames, references of {', '.join(str(n) for n in ref_frames)})")
    return k_max, None


def network_size(num_refs: int, test_frames: int, k_max: int, formulation: str = "paper",
                 couple_references: bool = True) -> tuple[int, int]:
    """Nodes and arcs of the flow network (``aligner.network``'s construction)."""
    N, m, K = int(num_refs), int(test_frames), 2 * int(k_max) + 1
    nodes = N * m * K
    shift = N * m * (K - 1)
    occlusion = N * max(m - 1, 0) * K + (max(N - 1, 0) * m * K if couple_references else 0)
    arcs = shift + occlusion + 2 * N * m
    if formulation == "exact":
        arcs += shift + occlusion  # infinite reverse shift edges, symmetric occlusion edges
    return nodes, arcs


def estimate(
    test_frames: int,
    ref_frames: Sequence[int],
    size: tuple[int, int],
    k_max: int,
    *,
    solver: str = "auto",
    formulation: str = "paper",
    couple_references: bool = True,
    colour: bool = False,
    native: tuple[int, int] | None = None,
    threads: int = 1,
) -> Estimate:
    """Bytes an alignment of these sequences will need (see the module docstring).

    Args:
        test_frames, ref_frames: frame counts (no image is read).
        size: the working ``(width, height)`` every frame is resized to.
        k_max: the shift range (an int; clamp it first).
        solver: as given to :func:`aligner.align` ("auto" resolves as it does).
        colour: also count RGB copies of the frames (``compare``'s ABLE-M).
        native: the largest native ``(width, height)`` of a frame file (from its header):
            the frames are decoded at that size before they are resized, ``threads`` at a
            time, each decoded image and its converted copy (:data:`DECODE_COPIES`) at
            3 bytes a pixel (colour) or 1 (grey).
    """
    w, h = int(size[0]), int(size[1])
    frames = int(test_frames) + sum(int(n) for n in ref_frames)
    pixels = frames * w * h
    frame_bytes = pixels * (4 if colour else 1)
    if native is not None:
        frame_bytes += max(1, int(threads)) * int(native[0]) * int(native[1]) * (3 if colour else 1) * DECODE_COPIES
    nodes, arcs = network_size(len(ref_frames), test_frames, k_max, formulation, couple_references)
    if solver == "auto":
        solver = "dp" if len(ref_frames) == 1 or not couple_references else "maxflow"
    per_node = BYTES_PER_NODE.get(solver, max(BYTES_PER_NODE.values()))
    return Estimate(frames, (w, h), frame_bytes, int(pixels * DESCRIPTOR_BYTES_PER_PIXEL), nodes, arcs,
                    nodes * per_node)


def check(est: Estimate, what: str = "this alignment", hint: str = "use a smaller --size or --k-max") -> Estimate:
    """Raise :class:`ResourceError` if ``est`` exceeds :func:`memory_limit`; else return it."""
    limit, why = memory_limit()
    if est.total_bytes > limit:
        raise ResourceError(f"{what} would need about {_gb(est.total_bytes)} of memory for {est.describe()}; "
                            f"the limit is {_gb(limit)} ({why}): {hint}")
    return est


#: resident bytes numba adds once it runs a kernel (llvmlite, the runtime, the cached
#: kernels loaded): measured on an alignment of 60 x 60 frames with PLACEMATCH_JIT=always,
#: peak RSS growth 165 MiB (never: 3 MiB); the default pays it once a call is large enough
#: for its compiled kernels (:func:`aligner.jit.wanted`)
JIT_RUNTIME_BYTES = 170 * 2**20
#: test rows per block of cosines in :func:`aligner.sequence_costs.node_costs` (its ROW_BLOCK)
_COST_ROW_BLOCK = 256
#: float64 arrays of one block alive at once in node_costs' numpy twin (``1 - cos``, the
#: z-scores and the two temporaries of their rounding: 4.2 blocks measured by tracemalloc
#: on a 256 x 3000 block)
_COST_BLOCKS = 4.2
#: float64 arrays of one block of rows alive at once in centred_unit (the rows as float64,
#: scaled, centred, divided by their lengths)
_CENTRE_TEMPS = 4
#: descriptor bytes per pixel when the extractor's length is not known from one blank frame
#: (a frame above :data:`_DESCRIBE_PROBE_PIXELS`): one float32 per pixel bounds the built-ins
DESCRIPTOR_BYTES_PER_PIXEL_BOUND = 4.0
_DESCRIBE_PROBE_PIXELS = 4_000_000


def descriptor_length(descriptor: str, size: tuple[int, int], conf: dict | None = None) -> int | None:
    """The extractor's descriptor length at ``size``, from describing one blank frame (a
    frame of at most :data:`_DESCRIBE_PROBE_PIXELS`); None when it cannot tell cheaply."""
    import numpy as np

    from .descriptors import get_extractor

    w, h = int(size[0]), int(size[1])
    if w * h > _DESCRIBE_PROBE_PIXELS:
        return None
    try:
        return int(get_extractor(descriptor, conf)(np.zeros((1, h, w), np.uint8)).shape[1])
    except Exception:  # noqa: BLE001 - the alignment itself reports an extractor that fails
        return None


def global_work_bytes(test_frames: int, ref_frames: Sequence[int], descriptor_length: int) -> tuple[int, bool]:
    """Peak bytes the default's arrays add beyond its input descriptors, and whether its
    compiled kernels run (then :data:`JIT_RUNTIME_BYTES` is part of the peak).

    Counted from the arrays :func:`aligner.global_align.global_costs` and
    :func:`aligner.global_dp.search` allocate, phase by phase (``V = 4 D``: a float32 row):

    - centring a run (:func:`~aligner.sequence_costs.centred_unit`, to float32): its unit
      rows ``V n`` and the float64 temporaries of one block of 1024 rows (four at a time),
      beside the test's unit rows ``V m``;
    - node costs of reference ``i`` (:func:`~aligner.sequence_costs.node_costs`): the
      reference's unit rows and both runs' quantised float32 copies ``V (m + 2 n)``, the
      int32 ``4 m n``, and a block of 256 test rows of float32 products (compiled z-scores)
      or, on the numpy twin, those products and about four float64 arrays of the block
      (``1 - cos``, the z-scores, the temporaries of their rounding), which the
      allocator keeps resident for the rest of the alignment once freed;
    - the line filter (:func:`~aligner.sequence_costs.sequence_filter`), in place over the
      int32 costs: compiled, its prefix sums (int32) and best line means (int16), ``6 m n``;
      its numpy twin, an int64 copy of the costs, int64 sums, counts and best, the found
      mask, and the three int64 temporaries of one line's mean beside the last line's
      mean, ``67 m n``;
    - the references side by side (more than one): the parts and their join, ``8 m S``;
    - the search: the costs ``4``, the backward values ``4`` and a choice byte, ``9 m S``,
      and compiled below :data:`aligner.global_dp.PARALLEL_BYTES` the forward values too
      (``4 m S``: the passes run at once) (the twins' rows are O(S)).

    The earlier references' filtered costs (``4 m`` per frame) are held through the later
    ones; numba's runtime (:data:`JIT_RUNTIME_BYTES`) from the first compiled call on. Which
    path runs is :func:`aligner.jit.wanted`'s rule applied to each call's twin estimate,
    the twins' seconds counted as they run.
    """
    from . import jit
    from .global_dp import PARALLEL_BYTES, twin_seconds
    from .sequence_costs import CENTRE_BLOCK, HALF_LENGTH, SLOPES, filter_twin_seconds, z_twin_seconds

    m, ns, D = int(test_frames), [int(n) for n in ref_frames], int(descriptor_length)
    S, V = sum(ns), 4 * D
    taps = len(SLOPES) * (2 * HALF_LENGTH + 1)
    rented, compiled = 0.0, False

    def uses_jit(seconds: float) -> bool:
        nonlocal rented, compiled
        if not jit.available():
            return False
        if compiled or jit.mode() == "always" or rented + seconds >= jit.START_UP_SECONDS:
            compiled = True
            return True
        rented += seconds
        return False

    jit_bytes = 0  # numba's runtime, resident from the first compiled call on
    resident = 0  # the blocks of products, kept by the allocator once freed (for the next block)

    def phase(nbytes: int) -> None:
        nonlocal peak
        peak = max(peak, int(nbytes) + jit_bytes + resident)

    def centring(n: int) -> int:
        return V * n + _CENTRE_TEMPS * 8 * min(CENTRE_BLOCK, n) * D

    peak = 0
    phase(centring(m))  # centring the test
    held = V * m  # the test's unit rows, through every reference
    for n in ns:
        phase(held + centring(n))
        fast_z = uses_jit(z_twin_seconds(m, n))
        jit_bytes = JIT_RUNTIME_BYTES if compiled else 0
        block = int((4 if fast_z else 4 + _COST_BLOCKS * 8) * min(_COST_ROW_BLOCK, m) * n)
        phase(held + V * (m + 2 * n) + 4 * m * n + block - resident)
        resident = max(resident, block)
        fast = uses_jit(filter_twin_seconds(m, n, taps))
        jit_bytes = JIT_RUNTIME_BYTES if compiled else 0
        phase(held + (6 if fast else 67) * m * n + 4 * m * n)
        held += 4 * m * n
    if len(ns) > 1:
        phase(V * m + 8 * m * S)
    fast = uses_jit(twin_seconds(m, S, 4))
    jit_bytes = JIT_RUNTIME_BYTES if compiled else 0
    phase((13 if fast and 4 * m * S <= PARALLEL_BYTES else 9) * m * S)
    return peak, compiled


def estimate_global(
    test_frames: int,
    ref_frames: Sequence[int],
    size: tuple[int, int] | None,
    *,
    descriptor_length: int | None = None,
    frames: bool = True,
    native: tuple[int, int] | None = None,
    threads: int = 1,
) -> Estimate:
    """Bytes the default (``formulation="global"``) will need at its peak.

    Args:
        test_frames, ref_frames: frame counts (from the listing; nothing is read).
        size: the working ``(width, height)``; None with ready descriptors (``frames=False``).
        descriptor_length: floats per descriptor (default: :func:`descriptor_length` of
            hog at ``size``, else :data:`DESCRIPTOR_BYTES_PER_PIXEL_BOUND` per pixel).
        frames: the frames are decoded (uint8 stacks of every run, held while aligned);
            False for ready descriptors.
        native, threads: as for :func:`estimate` (decoding at the native size).

    The float32 descriptors of every run are held throughout; the rest is
    :func:`global_work_bytes`. ``nodes`` reports the matrix's cells.
    """
    count = int(test_frames) + sum(int(n) for n in ref_frames)
    w, h = (int(size[0]), int(size[1])) if size is not None else (0, 0)
    if descriptor_length is None:
        descriptor_length = _hog_length(w, h)
    D = int(descriptor_length) if descriptor_length is not None else max(1, int(w * h * DESCRIPTOR_BYTES_PER_PIXEL_BOUND / 4))
    frame_bytes = count * w * h if frames else 0
    if frames and native is not None:
        frame_bytes += max(1, int(threads)) * int(native[0]) * int(native[1]) * DECODE_COPIES
    work, _ = global_work_bytes(test_frames, ref_frames, D)
    if frames:  # describing a run: its chunks of descriptors and their join
        work = max(work, max(int(test_frames), *map(int, ref_frames)) * D * 4)
    cells = int(test_frames) * sum(int(n) for n in ref_frames)
    return Estimate(count, (w, h), frame_bytes, count * D * 4, cells, 0, work)


def _hog_length(w: int, h: int) -> int | None:
    return descriptor_length("hog", (w, h)) if w and h else None


def _fits(est: Estimate) -> bool:
    return est.total_bytes <= memory_limit()[0]


def global_hint(test_frames: int, ref_frames: Sequence[int], size: tuple[int, int] | None,
                length: int | None, frames: bool, descriptor: str = "hog") -> str:
    """What to do about a default alignment that does not fit, for these inputs only: a
    smaller ``--size`` only where frames are described and some size makes it fit; else the
    longest test stretch that fits beside these references; else fewer references."""
    m, ns = int(test_frames), [int(n) for n in ref_frames]
    if frames and size is not None:
        w, h = size
        while w >= 16 and h >= 8:
            w, h = w // 2, h // 2
            if w * h > _DESCRIBE_PROBE_PIXELS:
                D = _length(descriptor, (w, h))
            else:
                D = descriptor_length(descriptor, (w, h))
                if D is None:  # the extractor cannot describe frames this small: not a hint that works
                    break
            if _fits(estimate_global(m, ns, (w, h), descriptor_length=D, frames=True)):
                return f"use a smaller --size, e.g. --size {w}x{h} (the frames and descriptors are most of it)"
    from .global_align import MAX_CELLS

    lo, hi = 0, min(m, MAX_CELLS // max(1, sum(ns)))
    while lo < hi:  # the longest test stretch that fits, by bisection on the estimate
        mid = (lo + hi + 1) // 2
        if _fits(estimate_global(mid, ns, size, descriptor_length=length, frames=frames)):
            lo = mid
        else:
            hi = mid - 1
    if lo >= min(m, 50):
        return (f"align the test in stretches of at most {lo:,} frames (a folder each) against these references, "
                f"or give fewer references")
    return (f"the {len(ns)} references ({sum(ns):,} frames) leave no room for a useful test stretch: give fewer or "
            "shorter references (a folder each)")


#: the beam search's working bytes beyond the runs and its per-frame results: one chunk's
#: bands (up to 2 x BEAMS windows of D_MAX x (CHUNK + 2 OVERLAP) + 2 MARGIN frames over
#: CHUNK + 2 OVERLAP rows, about 1.6 M cells at ~30 B: costs, filter, search) and the coarse
#: look (COARSE_CELLS), rounded up; numba's runtime besides
BEAM_WORK_BYTES = 160 * 2**20
#: per test frame and reference, the beam's results (state, marginals, candidates, per
#: reference best states and marginals, all int64)
BEAM_FRAME_BYTES = 8 * 40


def estimate_beam(test_frames: int, ref_frames: Sequence[int], size: tuple[int, int] | None, *,
                  descriptor_length: int | None = None, frames: bool = True) -> Estimate:
    """Bytes the default needs above :data:`aligner.global_align.MAX_CELLS`, where the beam
    search runs: the runs (as :func:`estimate_global` counts them), its bands and coarse
    look (:data:`BEAM_WORK_BYTES`), numba's runtime and the per-frame results. A bound from
    the arrays' sizes, not measured at three sizes as the whole-matrix estimate is."""
    two = estimate_global(1, [1], size, descriptor_length=descriptor_length, frames=frames)  # one frame of each run
    m, ns = int(test_frames), [int(n) for n in ref_frames]
    count = m + sum(ns)
    return Estimate(frames=count, size=two.size, frame_bytes=two.frame_bytes * count // 2,
                    descriptor_bytes=two.descriptor_bytes * count // 2, nodes=0, arcs=0,
                    network_bytes=BEAM_WORK_BYTES + JIT_RUNTIME_BYTES + BEAM_FRAME_BYTES * m * max(1, len(ns)))


def check_global_inputs(
    test: str | os.PathLike,
    refs: Sequence[str | os.PathLike],
    size: tuple[int, int] | None,
    *,
    features: Sequence[str | os.PathLike] | None = None,
    descriptor: str = "hog",
    max_width: int = 320,
    what: str = "align",
) -> tuple[int, list[int]]:
    """Refuse a default alignment that cannot fit, from the folders' listings and headers
    alone: no frame is read whole or decoded, no descriptor row is read.

    Frame counts come from :func:`aligner.sequences.count_images`, the frame size from the
    test's first frame's header (PNG/JPEG parsed, other formats by Pillow's lazy open),
    the descriptor length from the ``--features`` files' ``.npy`` headers (memory-mapped)
    or from the extractor on one blank frame. Then the whole matrix against
    :data:`aligner.global_align.MAX_CELLS` and :func:`estimate_global` against
    :func:`memory_limit`, each with a hint that applies to these inputs (:func:`global_hint`).

    Returns:
        ``(test frames, reference frames)``.

    Raises:
        ResourceError: it cannot fit (the message says what to change).
        ValueError: a folder or a features file that cannot be used (named).
    """
    from .global_align import MAX_CELLS
    from .sequences import count_images, file_header_dims, image_size, working_size

    counted = []
    for flag, folder in [("--test", test)] + [("--ref", r) for r in refs]:
        try:
            counted.append(count_images(folder))
        except ValueError as e:
            raise type(e)(f"{flag}: {e}") from None
    (m, first), *rest = counted
    ns = [n for n, _ in rest]
    D = None
    if features:
        from .features import feature_paths, features_header

        names = [_run_name(f) for f in (test, *refs)]
        heads = [features_header(p, n, name) for p, n, name in
                 zip(feature_paths(features, list(zip(names, [m, *ns]))), [m, *ns], names)]
        D = max(d for _, d in heads)
        size = None
    elif size is None:
        wh = file_header_dims(first) or image_size(test)
        size = working_size(*wh, max_width=max_width)
    if D is None:
        D = _length(descriptor, size)
    if m * sum(ns) > MAX_CELLS:
        # above the whole-matrix limit the beam search runs (aligner.beam): bands around a few
        # hypotheses, O(chunk) work, so what must fit is the runs and the per-frame results
        est = estimate_beam(m, ns, size, descriptor_length=D, frames=not features)
    else:
        est = estimate_global(m, ns, size, descriptor_length=D, frames=not features)
    limit, why = memory_limit()
    if est.total_bytes > limit:
        raise ResourceError(f"{what} would need about {_gb(est.total_bytes)} of memory for {est.describe_global()}; "
                            f"the limit is {_gb(limit)} ({why}): "
                            f"{global_hint(m, ns, size, D, not features, descriptor)}")
    return m, ns


def _length(descriptor: str, size: tuple[int, int]) -> int:
    return descriptor_length(descriptor, size) or max(1, int(size[0] * size[1] * DESCRIPTOR_BYTES_PER_PIXEL_BOUND / 4))


def _run_name(folder: str | os.PathLike) -> str:
    """A run's name as ``align`` names it (its folder, or the run above ``<run>/frames``)."""
    from pathlib import Path

    p = Path(folder)
    return p.parent.name if p.name == "frames" and p.parent.name else p.name


def check_folders(
    test: str | os.PathLike,
    refs: Sequence[str | os.PathLike],
    size: tuple[int, int],
    k_max: int | None,
    *,
    what: str,
    name: str = "--k-max",
    k_given: bool = True,
    **kwargs,
) -> tuple[int | None, str | None]:
    """:func:`clamp_k_max` and :func:`check` for folders of frames (counted, not read).

    ``k_max=None`` is estimated at the paper's default (half the shortest reference) and
    returned as None; a non-int (e.g. ``"auto"``) at the largest useful shift, returned as
    given. ``k_given=False``: ``k_max`` is the command's own (the velocity band), so the
    hint does not name ``name`` (an integer --k-max would drop the band). ``kwargs`` go to
    :func:`estimate`. Returns ``(k_max, note)``.
    """
    from .sequences import frame_threads, header_dims, list_images

    m = len(list_images(test))
    ms = [len(list_images(r)) for r in refs]
    # decoding happens at the native size (a 30000x30000 PNG is 8 MB on disk, 2.7 GB decoded):
    # the first frame's header of every folder, read without decoding (nor reading it whole)
    natives = [wh for wh in (header_dims(f) for f in (test, *refs)) if wh is not None]
    if natives:
        kwargs.setdefault("native", max(natives, key=lambda wh: wh[0] * wh[1]))
    kwargs.setdefault("threads", frame_threads())
    note = None
    if k_max is None:
        k_est = min(ms) // 2
    elif isinstance(k_max, bool) or not isinstance(k_max, int):
        k_est = useful_k_max(m, ms)
    else:
        k_max, note = clamp_k_max(k_max, m, ms, name)
        k_est = k_max
    est = estimate(m, ms, size, min(k_est, useful_k_max(m, ms)), **kwargs)
    # only what applies here: --size where the frames are most of it, --k-max where one was given
    fixes = (["--size"] if est.frame_bytes + est.descriptor_bytes > est.network_bytes else []) + (
        [name] if k_given and isinstance(k_max, int) and not isinstance(k_max, bool) else [])
    check(est, what, hint=f"use a smaller {' or '.join(fixes)}" if fixes else "align shorter runs (a folder each)")
    return k_max, note


__all__ = ["check_folders", "check_global_inputs", "estimate_global", "global_work_bytes", "global_hint",
           "descriptor_length", "JIT_RUNTIME_BYTES", "MAX_K_MAX", "MAX_BYTES", "MEMORY_FRACTION", "ResourceError", "Estimate", "available_memory",
           "memory_limit", "useful_k_max", "clamp_k_max", "network_size", "estimate", "check"]
