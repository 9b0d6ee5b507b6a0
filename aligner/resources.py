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
BYTES_PER_NODE = {"dp": 100, "maxflow": 600, "scipy": 800, "networkx": 5000}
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


#: bytes per cell (test frame x reference frame) of the default's whole-matrix search at its
#: peak (the sequence filter of one reference: its int32 costs, prefix sums, line sums and
#: output; then the search: the side-by-side costs, their reversed copy, the backward values
#: and one byte of choice), measured by tests/aligner/test_global.py against peak RSS
BYTES_PER_CELL_GLOBAL = 20


def estimate_global(test_frames: int, ref_frames: Sequence[int], size: tuple[int, int]) -> Estimate:
    """Bytes the default (``formulation="global"``) will need: frames, descriptors, and the
    whole ``m x sum(ref_frames)`` matrix at :data:`BYTES_PER_CELL_GLOBAL`."""
    w, h = int(size[0]), int(size[1])
    frames = int(test_frames) + sum(int(n) for n in ref_frames)
    pixels = frames * w * h
    cells = int(test_frames) * sum(int(n) for n in ref_frames)
    return Estimate(frames, (w, h), pixels, int(pixels * DESCRIPTOR_BYTES_PER_PIXEL), cells, 0,
                    cells * BYTES_PER_CELL_GLOBAL)


def check_folders(
    test: str | os.PathLike,
    refs: Sequence[str | os.PathLike],
    size: tuple[int, int],
    k_max: int | None,
    *,
    what: str,
    name: str = "--k-max",
    **kwargs,
) -> tuple[int | None, str | None]:
    """:func:`clamp_k_max` and :func:`check` for folders of frames (counted, not read).

    ``k_max=None`` is estimated at the paper's default (half the shortest reference) and
    returned as None; a non-int (e.g. ``"auto"``) at the largest useful shift, returned as
    given. ``kwargs`` go to :func:`estimate`. Returns ``(k_max, note)``.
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
    check(estimate(m, ms, size, min(k_est, useful_k_max(m, ms)), **kwargs), what)
    return k_max, note


__all__ = ["check_folders", "MAX_K_MAX", "MAX_BYTES", "MEMORY_FRACTION", "ResourceError", "Estimate", "available_memory",
           "memory_limit", "useful_k_max", "clamp_k_max", "network_size", "estimate", "check"]
