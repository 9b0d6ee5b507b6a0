"""The ground truth the metrics score against: :class:`GroundTruth` (re-exported by :mod:`aligner.metrics`).

Where every test frame truly is in every reference, and so which matches are correct:
frame, sets and metric kinds (see the class). Reading it from files is :mod:`aligner.truth`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np


class GroundTruthError(ValueError):
    """Ground truth that cannot score the given matches (the message says why)."""


@dataclass(frozen=True)
class GroundTruth:
    """Where every test frame truly is in every reference.

    Two kinds:

    - *frame* truth: ``true_frame[i, j]`` is the frame of reference ``i`` showing test frame
      ``j`` (``-1``: none); a match ``f`` is correct when ``|f - true_frame[i, j]| <= tolerance``
      frames;
    - *sets* truth (VPR-Bench's lists, correspondence files): ``sets[i]`` holds, per test
      frame, every frame of reference ``i`` that shows it (CSR: ``(indptr, indices)``); a
      match ``f`` is correct when ``|f - g| <= tolerance`` for some ``g`` of the set, and
      ``true_frame`` is the set's middle element;
    - *metric* truth: positions (``(m, d)`` for the test, ``(m_i, d)`` per reference; ``d = 1``
      for arc length ``s``); ``true_frame`` is the reference frame nearest to each test frame,
      and a match is correct when its position is within ``tolerance`` metres of the test
      frame's.

    Build one with :meth:`from_frames`, :meth:`identity`, :meth:`from_sets`,
    :meth:`from_positions` or :meth:`from_arclength` (files: :mod:`aligner.truth`).
    """

    true_frame: np.ndarray  # (N, m) int
    tolerance: float
    kind: str = "frames"  # "frames" | "sets" | "metric"
    test_pos: np.ndarray | None = None  # (m, d), metric truth only
    ref_pos: tuple[np.ndarray, ...] = field(default=())  # N x (m_i, d), metric truth only
    sets: tuple[tuple[np.ndarray, np.ndarray], ...] = field(default=())  # N x (indptr, indices), sets only

    def __post_init__(self) -> None:
        tf = np.atleast_2d(np.asarray(self.true_frame, dtype=np.int64))
        object.__setattr__(self, "true_frame", tf)
        if tf.shape[1] == 0 or tf.shape[0] == 0:
            raise GroundTruthError(f"ground truth is empty: true_frame has shape {tf.shape}")
        if not np.isfinite(self.tolerance) or self.tolerance < 0:
            raise GroundTruthError(f"tolerance must be a finite number >= 0, got {self.tolerance}")
        if self.kind not in ("frames", "sets", "metric"):
            raise GroundTruthError(f"ground truth kind must be 'frames', 'sets' or 'metric', got {self.kind!r}")
        if self.kind == "sets" and len(self.sets) != tf.shape[0]:
            raise GroundTruthError("sets ground truth needs one (indptr, indices) pair per reference")
        if self.kind == "metric":
            if self.test_pos is None or len(self.ref_pos) != tf.shape[0]:
                raise GroundTruthError("metric ground truth needs test positions and one position array per reference")

    # -- constructors -----------------------------------------------------------------
    @classmethod
    def from_frames(cls, true_frame: np.ndarray, tolerance: float) -> "GroundTruth":
        """Frame-index truth: ``true_frame`` ``(N, m)`` (or ``(m,)`` for one reference), ``-1`` = none."""
        return cls(np.atleast_2d(np.asarray(true_frame)), float(tolerance), "frames")

    @classmethod
    def identity(
        cls, m: int, num_references: int = 1, tolerance: float = 0, ref_lengths: Sequence[int] | None = None
    ) -> "GroundTruth":
        """Synchronised sequences (Gardens Point, Nordland): test frame ``j`` is frame ``j``.

        Frames beyond a reference's length (``ref_lengths``) have no true match there.
        """
        if m <= 0 or num_references <= 0:
            raise GroundTruthError(f"identity ground truth needs m > 0 and N > 0, got m={m}, N={num_references}")
        tf = np.tile(np.arange(m, dtype=np.int64), (num_references, 1))
        if ref_lengths is not None:
            if len(ref_lengths) != num_references:
                raise GroundTruthError(f"{len(ref_lengths)} reference lengths for {num_references} references")
            for i, n in enumerate(ref_lengths):
                tf[i, tf[i] >= n] = -1
        return cls(tf, float(tolerance), "frames")

    @classmethod
    def from_sets(cls, sets: Sequence[Sequence[Sequence[int]]], tolerance: float = 0) -> "GroundTruth":
        """Truth as lists: ``sets[i][j]`` = every frame of reference ``i`` showing test frame ``j``.

        An empty list means no true match there. Every reference lists all ``m`` test frames.
        """
        if len(sets) == 0:
            raise GroundTruthError("sets ground truth needs at least one reference")
        m = len(sets[0])
        csr, true = [], np.full((len(sets), m), -1, dtype=np.int64)
        for i, per_query in enumerate(sets):
            if len(per_query) != m:
                raise GroundTruthError(f"reference {i} lists {len(per_query)} test frames, reference 0 lists {m}")
            flat = [np.unique(np.asarray(g, dtype=np.int64)) for g in per_query]  # sorted, no duplicates
            counts = np.array([len(g) for g in flat], dtype=np.int64)
            indices = np.concatenate(flat) if counts.sum() else np.zeros(0, dtype=np.int64)
            indptr = np.r_[0, np.cumsum(counts)].astype(np.int64)
            has = counts > 0
            true[i, has] = indices[indptr[:-1][has] + counts[has] // 2]
            csr.append((indptr, indices))
        return cls(true, float(tolerance), "sets", sets=tuple(csr))

    @classmethod
    def from_positions(
        cls, test_pos: np.ndarray, ref_pos: Sequence[np.ndarray], tolerance_m: float
    ) -> "GroundTruth":
        """Metric truth from positions: test ``(m, d)``, references ``[(m_i, d), ...]`` (metres)."""
        test = np.asarray(test_pos, dtype=np.float64)
        if test.ndim == 1:
            test = test[:, None]
        if test.ndim != 2 or len(test) == 0:
            raise GroundTruthError(f"test positions must be a non-empty (m, d) array, got shape {test.shape}")
        refs = []
        for i, r in enumerate(ref_pos):
            r = np.asarray(r, dtype=np.float64)
            if r.ndim == 1:
                r = r[:, None]
            if r.ndim != 2 or len(r) == 0 or r.shape[1] != test.shape[1]:
                raise GroundTruthError(
                    f"reference {i} positions must be a non-empty (m_i, {test.shape[1]}) array, got shape {r.shape}"
                )
            refs.append(r)
        if not refs:
            raise GroundTruthError("metric ground truth needs at least one reference")
        if not np.all(np.isfinite(test)) or not all(np.all(np.isfinite(r)) for r in refs):
            raise GroundTruthError("positions must be finite")
        # nearest reference frame per test frame; chunked so 10k x 10k never builds a 10^8 matrix
        true = np.empty((len(refs), len(test)), dtype=np.int64)
        for i, r in enumerate(refs):
            for a in range(0, len(test), 2048):
                d = np.linalg.norm(test[a : a + 2048, None, :] - r[None, :, :], axis=2)
                true[i, a : a + 2048] = np.argmin(d, axis=1)
        return cls(true, float(tolerance_m), "metric", test, tuple(refs))

    @classmethod
    def from_arclength(
        cls, test_s: np.ndarray, ref_s: Sequence[np.ndarray], tolerance_m: float
    ) -> "GroundTruth":
        """Metric truth from arc lengths along one route (the simulator's ``s``, metres)."""
        return cls.from_positions(np.asarray(test_s, dtype=np.float64).reshape(-1, 1),
                                  [np.asarray(s, dtype=np.float64).reshape(-1, 1) for s in ref_s], tolerance_m)

    # -- queries ----------------------------------------------------------------------
    @property
    def num_queries(self) -> int:
        return int(self.true_frame.shape[1])

    @property
    def num_references(self) -> int:
        return int(self.true_frame.shape[0])

    @property
    def is_metric(self) -> bool:
        return self.kind == "metric"

    def _set_hits(self, i: int, frame: np.ndarray) -> np.ndarray:
        """``(m,)`` bool: ``frame[j]`` is within tolerance of some frame in reference ``i``'s set for ``j``."""
        indptr, indices = self.sets[i]
        owner = np.repeat(np.arange(self.num_queries), np.diff(indptr))
        near = np.abs(indices - frame[owner]) <= self.tolerance
        return np.bincount(owner[near], minlength=self.num_queries) > 0

    def true_match_mask(self) -> np.ndarray:
        """``(N, m)`` bool: reference ``i`` holds a correct match for test frame ``j``."""
        if not self.is_metric:
            return self.true_frame >= 0
        out = np.zeros(self.true_frame.shape, dtype=bool)
        for i, r in enumerate(self.ref_pos):
            d = np.linalg.norm(r[self.true_frame[i]] - self.test_pos, axis=1)
            out[i] = d <= self.tolerance
        return out

    def has_true_match(self) -> np.ndarray:
        """``(m,)`` bool: some reference holds a correct match for the query."""
        return self.true_match_mask().any(axis=0)

    def _check(self, ref: np.ndarray, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ref = np.asarray(ref, dtype=np.int64).ravel()
        frame = np.asarray(frame, dtype=np.int64).ravel()
        if ref.shape != (self.num_queries,) or frame.shape != ref.shape:
            raise GroundTruthError(
                f"matches for {ref.size} queries (frames {frame.size}) but ground truth has {self.num_queries}"
            )
        if np.any(ref >= self.num_references):
            raise GroundTruthError(
                f"a match names reference {int(ref.max())}, but ground truth has {self.num_references} references"
            )
        return ref, frame

    def error_m(self, ref: np.ndarray, frame: np.ndarray) -> np.ndarray:
        """``(m,)`` distance (metres) between each match and its query; ``inf`` where unmatched.

        Metric truth only (frame truth has no metres).
        """
        if not self.is_metric:
            raise GroundTruthError("error_m needs metric ground truth (positions or arc lengths)")
        ref, frame = self._check(ref, frame)
        err = np.full(self.num_queries, np.inf)
        for i, r in enumerate(self.ref_pos):
            sel = (ref == i) & (frame >= 0) & (frame < len(r))
            err[sel] = np.linalg.norm(r[frame[sel]] - self.test_pos[sel], axis=1)
        return err

    def is_correct(self, ref: np.ndarray, frame: np.ndarray) -> np.ndarray:
        """``(m,)`` bool: the match ``(ref[j], frame[j])`` of every query is correct."""
        ref, frame = self._check(ref, frame)
        if self.is_metric:
            return self.error_m(ref, frame) <= self.tolerance
        ok = (ref >= 0) & (frame >= 0)
        if self.kind == "sets":
            hit = np.zeros(self.num_queries, dtype=bool)
            for i in np.unique(ref[ok]):
                hit |= (ref == i) & self._set_hits(int(i), frame)
            return ok & hit
        j = np.arange(self.num_queries)
        t = np.where(ok, self.true_frame[np.where(ok, ref, 0), j], -1)
        return ok & (t >= 0) & (np.abs(frame - t) <= self.tolerance)

    def subset(self, refs: Sequence[int]) -> "GroundTruth":
        """The truth for some of the references only, in the given order (per-reference methods)."""
        refs = [int(i) for i in refs]
        bad = [i for i in refs if not 0 <= i < self.num_references]
        if not refs or bad:
            raise GroundTruthError(
                f"reference subset {refs} is empty or out of range for {self.num_references} references"
            )
        ref_pos = tuple(self.ref_pos[i] for i in refs) if self.is_metric else ()
        sets = tuple(self.sets[i] for i in refs) if self.sets else ()
        return GroundTruth(self.true_frame[refs], self.tolerance, self.kind, self.test_pos, ref_pos, sets)

    def with_tolerance(self, tolerance: float) -> "GroundTruth":
        """The same truth judged with another tolerance (frames or metres, as before)."""
        return GroundTruth(self.true_frame, float(tolerance), self.kind, self.test_pos, self.ref_pos, self.sets)

    def describe(self) -> dict[str, Any]:
        """JSON-friendly description (kind, tolerance and its unit)."""
        return {"kind": self.kind, "tolerance": self.tolerance, "unit": "m" if self.is_metric else "frames"}


__all__ = ["GroundTruth", "GroundTruthError"]
