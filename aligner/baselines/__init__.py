"""The rivals of the max-flow aligner, written from their papers, behind one interface.

Every baseline is a module with a ``default_conf`` dict and
``match(test, references, conf=None) -> Matches``, the same result type as ``align``:

- ``seqslam``: SeqSLAM with OpenSeqSLAM's defaults (:mod:`.seqslam`);
- ``ablem``: ABLE-M, binary descriptors matched over the last L frames (:mod:`.ablem`);
- ``nearest``: single-frame nearest neighbour on ``align``'s descriptors (:mod:`.nearest`);
- ``random``: a uniform guess within the search window, the floor (:mod:`.random_window`);
- ``dag``: Naseer et al.'s DAG shortest path with hidden "no match" nodes (:mod:`.dag`);
- ``diagonal``: test frame ``j`` = reference frame ``j``, the floor of synchronised data
  (:mod:`.diagonal`).

SeqSLAM and ABLE-M match one reference at a time, as published; given several references
each is matched separately and the lowest score over references wins ("best over
references"). Pass a single reference to get the per-reference method. Every baseline takes
``k_max``: candidates of test frame ``j`` are reference frames ``j + k`` with
``|k| <= k_max`` (the max-flow network's range); ``None`` searches the whole reference.

Inputs (test and each reference) may be a folder of images, an
:class:`~aligner.sequences.ImageSequence`, an ``(n, H, W)`` grey or ``(n, H, W, 3)`` RGB
uint8 stack, or an ``(n, D)`` array taken as ready descriptors of the method's extractor.
"""
from __future__ import annotations

import importlib
import time
from pathlib import Path
from types import ModuleType
from typing import Any, Sequence, Union

import numpy as np

from ..descriptors import Extractor, get_extractor
from ..candidates import suppressed_top_k, window_first
from ..matches import Matches
from ..sequences import ImageSequence, list_images, load_sequence, read_frames, resize
from .. import lazy

cv2 = lazy.module("cv2")  # OpenCV's ~40 ms import only when a frame is decoded or described

#: baseline name -> module (imported when first used)
BASELINES: dict[str, str] = {
    "seqslam": "aligner.baselines.seqslam",
    "ablem": "aligner.baselines.ablem",
    "nearest": "aligner.baselines.nearest",
    "random": "aligner.baselines.random_window",
    "dag": "aligner.baselines.dag",
    "diagonal": "aligner.baselines.diagonal",
}

SequenceLike = Union[str, Path, ImageSequence, np.ndarray]


class BaselineError(ValueError):
    """Bad input or configuration for a baseline; the message names it."""


def available() -> list[str]:
    """Names of the baselines."""
    return sorted(BASELINES)


def get_baseline(name: str) -> ModuleType:
    """The module of a named baseline (``match`` and ``default_conf``)."""
    if name not in BASELINES:
        raise BaselineError(f"unknown baseline {name!r}; available: {available()}")
    return importlib.import_module(BASELINES[name])


def run_baseline(name: str, test: SequenceLike, references: Sequence[SequenceLike], conf: dict | None = None) -> Matches:
    """Run the named baseline (see the module docstring for the inputs)."""
    return get_baseline(name).match(test, references, conf)


def merge_conf(default: dict[str, Any], conf: dict[str, Any] | None, who: str) -> dict[str, Any]:
    """``conf`` over ``default``; an unknown key is an error naming the baseline."""
    conf = dict(conf or {})
    unknown = set(conf) - set(default)
    if unknown:
        raise BaselineError(f"baseline {who!r}: unknown option(s) {sorted(unknown)}; known: {sorted(default)}")
    out = {**default, **conf}
    k = out.get("k_max")
    if k is not None and (not isinstance(k, (int, np.integer)) or isinstance(k, bool) or k < 0):
        raise BaselineError(f"baseline {who!r}: k_max must be None (whole reference) or an integer >= 0, got {k!r}")
    top = out.get("top_k", 1)
    if not isinstance(top, (int, np.integer)) or top < 1:
        raise BaselineError(f"baseline {who!r}: top_k must be an integer >= 1, got {top!r}")
    return out


def as_reference_list(references: Any, who: str) -> list:
    """References as a non-empty list (a single sequence is accepted as one reference)."""
    if isinstance(references, (str, Path, ImageSequence)) or (
        isinstance(references, np.ndarray) and references.dtype != object
    ):
        references = [references]
    references = list(references)
    if not references:
        raise BaselineError(f"baseline {who!r}: no reference sequence given")
    return references


def load_colour(folder: str | Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """A folder of images as ``(n, H, W, 3)`` RGB uint8 (natural order, resized to ``size``)."""
    return read_frames(list_images(Path(folder)), size, rgb=True)[0]


def frames_of(source: SequenceLike, size: tuple[int, int] | None, colour: bool, label: str) -> np.ndarray:
    """Frames of one input: grey ``(n, H, W)``, or RGB ``(n, H, W, 3)`` when ``colour`` and available."""
    if isinstance(source, (str, Path)):
        if colour:
            return load_colour(source, size)
        return load_sequence(source, size).images
    if isinstance(source, ImageSequence):
        return load_sequence(source, size).images
    arr = np.asarray(source)
    if arr.ndim == 4 and arr.shape[-1] == 3 and arr.dtype == np.uint8:
        if size is not None:
            arr = np.stack([resize(im, size) for im in arr])
        if colour:
            return arr
        return load_sequence(arr, size).images
    if arr.ndim == 3 and arr.dtype == np.uint8:
        return load_sequence(arr, size).images
    raise BaselineError(
        f"{label}: expected a folder, an ImageSequence, (n, H, W[, 3]) uint8 frames or (n, D) descriptors, "
        f"got an array of shape {arr.shape} dtype {arr.dtype}"
    )


def describe(
    source: SequenceLike, extractor: Extractor, size: tuple[int, int] | None, label: str
) -> np.ndarray:
    """Descriptor rows of one input; a 2-D array is taken as descriptors already."""
    if isinstance(source, np.ndarray) and source.ndim == 2:
        if len(source) == 0:
            raise BaselineError(f"{label}: no frames (empty descriptor array)")
        if extractor.binary and source.dtype != np.uint8:
            raise BaselineError(
                f"{label}: descriptors for {extractor.name!r} must be bit-packed uint8, got {source.dtype}"
            )
        return source if extractor.binary else np.asarray(source, dtype=np.float32)
    frames = frames_of(source, size, bool(getattr(extractor, "needs_colour", False)), label)
    return extractor(frames)


def describe_all(
    test: SequenceLike,
    references: Sequence[SequenceLike],
    descriptor: str | Extractor,
    descriptor_conf: dict | None,
    size: tuple[int, int] | None,
    who: str,
) -> tuple[np.ndarray, list[np.ndarray], float]:
    """Descriptors of the test and every reference with one extractor; seconds spent.

    Without ``size``, folders and sequences are loaded at the test's frame size, so every
    descriptor has one length.
    """
    t0 = time.perf_counter()
    extractor = get_extractor(descriptor, descriptor_conf)
    if size is None and not (isinstance(test, np.ndarray) and test.ndim == 2):
        if isinstance(test, (str, Path)):
            first = list_images(Path(test))[0]  # one file tells the size; no need to load them all
            im = cv2.imread(str(first), cv2.IMREAD_GRAYSCALE)
            if im is None:
                raise BaselineError(f"image file {first} cannot be read as an image")
            size = (int(im.shape[1]), int(im.shape[0]))
        elif isinstance(test, ImageSequence):
            size = test.size
        elif isinstance(test, np.ndarray) and test.ndim in (3, 4):
            size = (int(test.shape[2]), int(test.shape[1]))
    x = describe(test, extractor, size, f"baseline {who!r}: test sequence")
    ys = [describe(r, extractor, size, f"baseline {who!r}: reference {i}") for i, r in enumerate(references)]
    for i, y in enumerate(ys):
        if y.shape[1] != x.shape[1]:
            raise BaselineError(
                f"baseline {who!r}: reference {i} descriptors have {y.shape[1]} values, the test's {x.shape[1]}; "
                "give one frame size (size=(W, H)) for all sequences"
            )
    return x, ys, time.perf_counter() - t0


def window_mask(m_ref: int, m: int, k_max: int | None) -> np.ndarray:
    """``(m_ref, m)`` bool: reference frame ``r`` is a candidate of test frame ``j`` (``|r - j| <= k_max``)."""
    if k_max is None:
        return np.ones((m_ref, m), dtype=bool)
    r = np.arange(m_ref)[:, None]
    j = np.arange(m)[None, :]
    return np.abs(r - j) <= k_max


def matches_from_scores(
    method: str,
    scores: Sequence[np.ndarray],
    k_max: int | None,
    top_k: int,
    info: dict[str, Any],
    rank_scores: Sequence[np.ndarray] | None = None,
) -> Matches:
    """:class:`Matches` from per-reference candidate scores ``(m_i, m)`` (lower is better).

    Within each reference the best candidate inside the window is the local match; the
    lowest local score over references is the global best ("best over references");
    ``ranked_*`` holds the ``top_k`` best candidates over all references, the best match
    first and every later one more than :data:`aligner.candidates.TOLERANCE` frames from
    the earlier ones in its reference (:func:`aligner.candidates.suppressed_top_k`); with a
    window, its places first, then the rest of the reference by the same score.
    ``rank_scores`` (same shapes, default ``scores``) rank the candidates after the best
    match, for a method whose own scores name too few (the diagonal's one per reference).
    """
    m = scores[0].shape[1]
    n = len(scores)
    local_frame = np.full((n, m), -1, dtype=np.int64)
    local_cost = np.full((n, m), np.inf)
    masked = []
    for i, s in enumerate(scores):
        s = np.where(window_mask(s.shape[0], m, k_max), s, np.inf)
        s = np.where(np.isnan(s), np.inf, s)
        masked.append(s)
        best = np.argmin(s, axis=0)
        cost = s[best, np.arange(m)]
        ok = np.isfinite(cost)
        local_frame[i, ok] = best[ok]
        local_cost[i] = cost
    best_ref = np.argmin(local_cost, axis=0)
    score = local_cost[best_ref, np.arange(m)]
    found = np.isfinite(score)
    best_frame = np.where(found, local_frame[best_ref, np.arange(m)], -1)
    best_ref = np.where(found, best_ref, -1)

    # the best match forced first (bit for bit today's), then the rest of the top_k by score
    # with suppression (:mod:`aligner.candidates`): K different places, not K neighbours
    if rank_scores is not None:
        masked = [np.where(window_mask(r.shape[0], m, k_max), r, np.inf) for r in rank_scores]
    elif k_max is not None:
        # the window's places first, then the rest of the reference by the same score
        masked = window_first(scores, [window_mask(s.shape[0], m, k_max) for s in scores])
    ranked_ref, ranked_frame = suppressed_top_k(masked, best_ref, best_frame, int(top_k))
    return Matches(method, best_ref, best_frame, score, local_frame, local_cost, ranked_ref, ranked_frame, info)


__all__ = [
    "BASELINES",
    "BaselineError",
    "available",
    "get_baseline",
    "run_baseline",
    "merge_conf",
    "describe_all",
    "window_mask",
    "matches_from_scores",
]
