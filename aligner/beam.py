"""Beam search: the default's model searched in bands around a few hypotheses, linear in the run's length.

Above :data:`aligner.global_align.MAX_CELLS` the whole ``m x S`` matrix of the default
formulation does not fit (10^6 test frames against four 10^6-frame references is 4 x 10^12
cells). This search runs the same model -- the same sequence costs, the same moves, hidden
state, jumps and free ends -- on a band of the matrix that follows a few hypotheses:

1. **Chunks.** The test is cut into cores of :data:`CHUNK` frames; each chunk searches its
   core plus :data:`OVERLAP` frames either side (the free start and end of a chunk settle
   in its overlap, and only the core's frames are kept).
2. **Hypotheses and their windows.** A hypothesis is a reference position ``p`` at a test
   row ``j`` of the chunk. Its window is the reference frames any path of the model can
   reach from it over the chunk without a jump: ``p - D_MAX (j - r0) .. p + D_MAX (r1 - j)``
   (advances are ``0 .. D_MAX`` per frame), plus :data:`MARGIN` frames for the hypothesis's
   own error. The width depends on D_MAX and the chunk's length only -- never on ``m``.
   A chunk keeps at most :data:`BEAMS` hypotheses from the chunk before it (its path's
   state, each reference's best state and the next-best candidates by min-marginal, all at
   the row where this chunk starts), plus up to :data:`BEAMS` more when it relocalises.
3. **Exact costs on the band.** Each window's costs are computed on its cells only (plus
   the half-length of the lines around them), with each test row's background taken, as in
   :func:`aligner.sequence_costs.node_costs`, from evenly spaced samples of the *whole*
   reference: every band cell holds exactly the whole matrix's cost (tests hold it to that).
4. **The exact kernel on the band.** The windows, side by side, are searched by
   :func:`aligner.global_dp.search` as if they were references: an advance inside a window
   is the model's advance, a move between windows is the model's jump (overlapping windows
   of one reference are merged first, so no free advance is turned into a jump).
5. **Relocalisation.** At the start, every :data:`RELOCALISE_EVERY` chunks, and when a
   chunk loses its hypotheses (more than :data:`LOST_HIDDEN` of its core is hidden or
   unsure, :meth:`BeamSearch.lost`, or it has no hypothesis), a coarse global look --
   block means of ``s`` frames of the test around the chunk against block means of every
   reference, the same sequence costs and search at ``1/s`` scale, ``s`` the smallest power
   of two that keeps the look under :data:`COARSE_CELLS` -- proposes new hypotheses, and a
   lost chunk is searched again with them. So a detour, a jump ahead or a change of
   reference is recovered within the chunk where it happens.

Nodes per chunk are at most ``2 BEAMS`` windows of ``D_MAX (CHUNK + 2 OVERLAP) + 2 (MARGIN
+ s) + 1`` columns, times ``CHUNK + 2 OVERLAP`` rows, and a look at most ``COARSE_CELLS``:
constants, never growing with ``m``, so the search is O(m) in nodes, and its memory is that
of one chunk plus the per-frame outputs (O(m), ~250 B a frame) and the block means of the
references (O(S / s)). The counts are in :attr:`BeamPath.stats` (``nodes``,
``peak_chunk_cells``, ``coarse_nodes``, ``relocalisations``, ``researched``).

Where the band holds the whole matrix's optimum path, the band's optimum is that path (the
band is a subset of the states, and the path is in it; a test holds it); elsewhere the
beam's energy can only be above the optimum. The confidences (min-marginals) are the
chunk's, re-based on the whole path's energy.

Measured against the exact whole-matrix search on the suite's cases, the beam forced by
``max_cells=0`` (``scripts/bench_scale.py --agreement --every 4``: 28 cases, 15,934 test
frames; docs/results/scale/agreement.md): the pick differs on 1.13 % of the frames (frame-
weighted; on 23 of 28 cases on none), the beam's energy is above the exact optimum on 4 of
28 cases (stop-and-go, two multi-reference cases, one Gardens Point pair: a search error
of the beam, at most 9.5 z units over a run) and never below it; mean accuracy within +-2
frames 0.8975 both (beam - whole per case -0.007 .. +0.006). The stride of 4 picked seed-0
cases only (the tuning half).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .global_dp import GlobalPath, search
from .products import products32, quantise32, scale32
from .sequence_costs import (BACKGROUND_SAMPLES, CENTRE_BLOCK, HALF_LENGTH, ROW_BLOCK, SCALE, SLOPES, Z_CLIP, line_offsets,
                             node_costs, sequence_filter)

#: test frames per chunk's core
CHUNK = 128
#: test frames either side of the core each chunk also searches (its free ends settle there)
OVERLAP = 32
#: reference frames a hypothesis's window adds either side for the hypothesis's own error
MARGIN = 32
#: hypotheses kept per chunk (and added by a relocalisation)
BEAMS = 5
#: a chunk whose core is hidden or unsure on more than this share has lost its hypotheses
LOST_HIDDEN = 0.5
#: a frame is unsure when its pick beats the paths that do not match it by less than this
#: (z units; on the synthetic city the 90th percentile of on-route frames' score is -0.17,
#: the median of off-route frames' +0.03)
UNSURE = 0.25
#: chunks between routine relocalisations (a better reference, or a jump the band missed)
RELOCALISE_EVERY = 4
#: cells of one coarse look (its stride s is the smallest power of two that fits)
COARSE_CELLS = 2 * 10**6
#: test frames a coarse look spans (centred on the chunk)
COARSE_SPAN = 512

CONFS: dict[str, dict[str, Any]] = {
    "default": {"chunk": CHUNK, "overlap": OVERLAP, "margin": MARGIN, "beams": BEAMS, "lost_hidden": LOST_HIDDEN,
                "relocalise_every": RELOCALISE_EVERY, "coarse_cells": COARSE_CELLS, "coarse_span": COARSE_SPAN},
}


class BeamError(ValueError):
    """A configuration or input the beam search cannot take; the message names it."""


@dataclass
class BeamPath(GlobalPath):
    """:class:`aligner.global_dp.GlobalPath` of the whole run from the beam search (states
    are the references' side by side, as the whole search's), plus what the search did."""

    stats: dict[str, Any] = field(default_factory=dict)


def check_conf(conf: dict[str, Any] | None, half: int, d_max: int) -> dict[str, Any]:
    """The configuration over :data:`CONFS` ``["default"]``, checked before any work."""
    out = dict(CONFS["default"])
    unknown = set(conf or {}) - set(out)
    if unknown:
        raise BeamError(f"beam conf: unknown key(s) {sorted(unknown)}; known: {sorted(out)}")
    out.update(conf or {})
    for k, v in out.items():
        if k == "lost_hidden":
            if not (isinstance(v, (int, float)) and 0 < float(v) <= 1):
                raise BeamError(f"beam conf lost_hidden must be in (0, 1], got {v!r}")
        elif isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) < (0 if k == "margin" else 1):
            raise BeamError(f"beam conf {k} must be a {'non-negative' if k == 'margin' else 'positive'} integer, got {v!r}")
    line = 2 * half + 1
    if out["chunk"] < line:
        raise BeamError(f"beam conf chunk ({out['chunk']}) must be at least one line ({line} frames: half-length {half})")
    if out["overlap"] < half:
        raise BeamError(f"beam conf overlap ({out['overlap']}) must be at least the line half-length ({half}): "
                        "the chunk's free ends settle there")
    if d_max < 1:
        raise BeamError(f"the beam search needs d_max >= 1, got {d_max}")
    return out


# --------------------------------------------------------------------------- exact band costs


class Run:
    """One run's descriptors (any array, a memory map included) with the centring of
    :func:`aligner.sequence_costs.centred_unit` computed once, so that any rows' quantised
    unit vectors are those of the whole run, bit for bit (every later step is per row)."""

    def __init__(self, desc: np.ndarray, name: str) -> None:
        if desc.ndim != 2 or 0 in desc.shape:
            raise BeamError(f"{name}: expected a non-empty (n, D) array, got shape {desc.shape}")
        self.desc, self.name, self.n = desc, name, len(desc)
        # centred_unit's arithmetic exactly: the scale, then the mean summed a block at a time
        self.peak = 0.0
        for a in range(0, self.n, CENTRE_BLOCK):
            x = np.asarray(desc[a:a + CENTRE_BLOCK], dtype=np.float64)
            if not np.isfinite(x).all():
                raise BeamError(f"{name}: descriptors hold NaN or infinite values")
            self.peak = max(self.peak, float(np.abs(x).max()))
        self.scale = 1.0 / self.peak if self.peak > 0 else 1.0
        self.mean = np.zeros(desc.shape[1])
        for a in range(0, self.n, CENTRE_BLOCK):
            self.mean += (np.asarray(desc[a:a + CENTRE_BLOCK], dtype=np.float64) * self.scale).sum(axis=0)
        self.mean /= self.n
        self.Q = scale32(desc.shape[1])

    def units(self, lo: int, hi: int, step: int = 1) -> np.ndarray:
        """Quantised unit rows ``lo:hi:step``."""
        return self._unit(np.asarray(self.desc[lo:hi:step], dtype=np.float64))

    def block_means(self, s: int) -> np.ndarray:
        """Quantised unit rows of the means of consecutive blocks of ``s`` frames (the last
        block may be shorter), streamed so a memory-mapped run is never read whole."""
        out = []
        step = s * max(1, 65536 // s)
        for a in range(0, self.n, step):
            x = np.asarray(self.desc[a:a + step], dtype=np.float64)
            k = -(-len(x) // s)
            sums = np.add.reduceat(x, np.arange(0, len(x), s), axis=0)
            counts = np.diff(np.r_[np.arange(0, len(x), s), len(x)])[:, None]
            out.append(sums[:k] / counts)
        return self._unit(np.concatenate(out))

    def _unit(self, x: np.ndarray) -> np.ndarray:
        # per row as centred_unit makes it (float32 unit rows), then quantise32's integers
        b = np.asarray(x, dtype=np.float64) * self.scale - self.mean
        norm = np.linalg.norm(b, axis=1, keepdims=True)
        unit = np.divide(b, norm, out=np.zeros_like(b), where=norm > 1e-12).astype(np.float32)
        return quantise32(unit, self.name)[0]


class BandCosts:
    """Cells of the whole ``m x S`` sequence-cost matrix of :func:`aligner.global_align.global_costs`,
    computed only where asked (module docstring, step 3)."""

    def __init__(self, test: Run, refs: Sequence[Run], half: int) -> None:
        self.test, self.refs, self.half, self.m = test, list(refs), int(half), test.n
        self.pad = int(np.abs(line_offsets(SLOPES, self.half)).max(initial=0))
        # each reference's background columns, as row_background samples them
        self.sample_units = []
        for r in self.refs:
            cols = np.unique(np.linspace(0, r.n - 1, min(r.n, BACKGROUND_SAMPLES)).round().astype(np.int64))
            self.sample_units.append(r._unit(np.asarray(r.desc[cols], dtype=np.float64)))
        self._bg: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self.cells = 0
        self.unscale = 1.0 / (test.Q * test.Q)

    def _background_block(self, ref: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        # node_costs takes the background of ROW_BLOCK rows at a time, and its floor (for
        # rows with no spread) is a median over those rows: so blocks, aligned as there
        key = (ref, b)
        if key not in self._bg:
            if len(self._bg) > 64:
                self._bg.pop(next(iter(self._bg)))
            a = self.test.units(b * ROW_BLOCK, min(self.m, (b + 1) * ROW_BLOCK))
            sub = 1.0 - products32(a, self.sample_units[ref]).astype(np.float64) * self.unscale
            med = np.median(sub, axis=1)
            mad = np.median(np.abs(sub - med[:, None]), axis=1) * 1.4826
            floor = max(float(np.median(mad)) * 1e-3, 1e-9)
            self._bg[key] = (med, np.maximum(mad, floor))
        return self._bg[key]

    def background(self, ref: int, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray]:
        parts = [self._background_block(ref, b) for b in range(lo // ROW_BLOCK, (hi - 1) // ROW_BLOCK + 1)]
        med = np.concatenate([p[0] for p in parts])
        spread = np.concatenate([p[1] for p in parts])
        o = lo - (lo // ROW_BLOCK) * ROW_BLOCK
        return med[o:o + hi - lo], spread[o:o + hi - lo]

    def window(self, ref: int, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """``(r1 - r0, c1 - c0)`` int32: the whole matrix's costs of reference ``ref`` there."""
        n = self.refs[ref].n
        pr0, pr1 = max(0, r0 - self.half), min(self.m, r1 + self.half)
        pc0, pc1 = max(0, c0 - self.pad), min(n, c1 + self.pad)
        # every tap of every line of an asked cell lies inside the padded block, or outside
        # the whole matrix where the block reaches its edge: the lines see what they see there
        d = 1.0 - products32(self.test.units(pr0, pr1), self.refs[ref].units(pc0, pc1)).astype(np.float64) * self.unscale
        med, spread = self.background(ref, pr0, pr1)
        z = (d - med[:, None]) / spread[:, None]
        np.clip(z, -Z_CLIP, Z_CLIP, out=z)
        q = np.rint(z * SCALE).astype(np.int32)
        self.cells += q.size
        out = sequence_filter(q, SLOPES, self.half, in_place=True)
        return out[r0 - pr0:r1 - pr0, c0 - pc0:c1 - pc0]


# --------------------------------------------------------------------------- windows


def merge_windows(windows: Sequence[tuple[int, int, int]], gap: int) -> list[tuple[int, int, int]]:
    """``(ref, lo, hi)`` intervals merged where they overlap or lie within ``gap`` frames
    (an advance across the gap would otherwise be charged as a jump), sorted."""
    out: list[list[int]] = []
    for ref, lo, hi in sorted(windows):
        if out and out[-1][0] == ref and lo <= out[-1][2] + gap:
            out[-1][2] = max(out[-1][2], hi)
        else:
            out.append([ref, lo, hi])
    return [tuple(w) for w in out]  # type: ignore[misc]


@dataclass
class Chunk:
    """One chunk's search: rows ``r0:r1``, its windows and the kernel's answer on them."""

    r0: int
    r1: int
    windows: list[tuple[int, int, int]]
    path: GlobalPath
    ref_of: np.ndarray  # per window state: its reference
    frame_of: np.ndarray  # per window state: its reference frame

    def to_global(self, state: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        s = np.maximum(state, 0)
        return np.where(state >= 0, offsets[self.ref_of[s]] + self.frame_of[s], -1)


class BeamSearch:
    """The search of one run (module docstring); :meth:`run` -> :class:`BeamPath`."""

    def __init__(self, test_desc: np.ndarray, ref_descs: Sequence[np.ndarray], *, half: int, d_max: int, hidden: int,
                 jump: int, window: int, candidates: int, conf: dict[str, Any] | None = None) -> None:
        self.conf = check_conf(conf, half, d_max)
        self.test = Run(test_desc, "test")
        self.refs = [Run(r, f"reference {i}") for i, r in enumerate(ref_descs)]
        self.lengths = tuple(r.n for r in self.refs)
        self.offsets = np.cumsum((0,) + self.lengths)[:-1]
        self.m, self.half, self.d_max = self.test.n, int(half), int(d_max)
        self.hidden, self.jump, self.window, self.candidates = int(hidden), int(jump), int(window), int(candidates)
        self.costs = BandCosts(self.test, self.refs, self.half)
        self._coarse: dict[int, list[np.ndarray]] = {}
        self.stats: dict[str, Any] = {"chunks": 0, "relocalisations": 0, "researched": 0, "nodes": 0,
                                      "coarse_nodes": 0, "peak_chunk_cells": 0, "conf": dict(self.conf)}

    # ------------------------------------------------------------------ hypotheses

    def _window_of(self, ref: int, p: int, j: int, r0: int, r1: int, extra: int = 0) -> tuple[int, int, int]:
        M = self.conf["margin"] + extra
        lo = max(0, p - self.d_max * (j - r0) - M)
        hi = min(self.lengths[ref], p + self.d_max * (r1 - j) + M + 1)
        return ref, lo, max(hi, lo + 1)

    def _split(self, state: int) -> tuple[int, int]:
        ref = int(np.searchsorted(self.offsets, state, side="right") - 1)
        return ref, int(state - self.offsets[ref])

    def continuation(self, prev: Chunk, row: int, r0: int, r1: int) -> list[tuple[int, int, int]]:
        """Hypotheses at ``row`` from the chunk before: its path's state, each reference's
        best state, then its candidates by min-marginal (global states)."""
        i = row - prev.r0
        gp = prev.path
        order = [prev.to_global(gp.state[i:i + 1], self.offsets)[0]]
        blocks = [(int(gp.block_marginal[b, i]), int(prev.to_global(gp.block_state[b, i:i + 1], self.offsets)[0]))
                  for b in range(gp.block_state.shape[0])]
        order += [s for _, s in sorted(blocks)]
        order += list(prev.to_global(gp.cand_state[i], self.offsets))
        return self._choose([self._split(s) + (row,) for s in order if s >= 0], r0, r1, 0)

    def _choose(self, hyps: Sequence[tuple[int, int, int]], r0: int, r1: int, extra: int) -> list[tuple[int, int, int]]:
        kept: list[tuple[int, int, int]] = []
        for ref, p, j in hyps:
            # a hypothesis near one kept already adds (almost) no states: the next one instead
            if any(k[0] == ref and abs((p - self.d_max * (j - r0)) - (k[1] - self.d_max * (k[2] - r0))) <= self.conf["margin"]
                   for k in kept):
                continue
            kept.append((ref, p, j))
            if len(kept) == self.conf["beams"]:
                break
        return [self._window_of(ref, p, j, r0, r1, extra) for ref, p, j in kept]

    def relocalise(self, r0: int, r1: int) -> list[tuple[int, int, int]]:
        """Hypotheses from a coarse global look at rows ``r0:r1`` (module docstring, step 5)."""
        span = max(self.conf["coarse_span"], r1 - r0)
        c0 = max(0, min((r0 + r1) // 2 - span // 2, self.m - span))
        c1 = min(self.m, c0 + span)
        S = sum(self.lengths)
        s = 1
        while (-(-(c1 - c0) // s)) * sum(-(-n // s) for n in self.lengths) > self.conf["coarse_cells"]:
            s *= 2
        if s not in self._coarse:
            self._coarse[s] = [r.block_means(s) for r in self.refs]
        # the test's blocks aligned on the run (block b = frames b s .. b s + s - 1)
        b0, b1 = c0 // s, -(-c1 // s)
        test = self.test._unit(np.stack([np.asarray(self.test.desc[b * s:min(self.m, (b + 1) * s)], np.float64).mean(axis=0)
                                         for b in range(b0, b1)]))
        refs = self._coarse[s]
        # node_costs quantises unit rows itself: hand it the quantised rows scaled back
        test, refs = test / np.float32(self.test.Q), [r / np.float32(self.test.Q) for r in refs]
        lengths = tuple(len(r) for r in refs)
        # lines of the same span in frames (at least 2 blocks either side)
        half = max(1, min(self.half // s if self.half >= 2 * s else 2, (min(len(test), *lengths) - 1) // 4))
        cost = np.concatenate([sequence_filter(node_costs(test, r), SLOPES, half, in_place=True) for r in refs], axis=1)
        self.stats["coarse_nodes"] += cost.size
        self.stats["relocalisations"] += 1
        gp = search(np.ascontiguousarray(cost), lengths, d_max=self.d_max, hidden=self.hidden, jump=self.jump,
                    window=max(1, self.conf["margin"] // s), candidates=self.conf["beams"])
        offs = np.cumsum((0,) + lengths)[:-1]
        hyps = []
        # candidates at the chunk's first, middle and last rows, best first, interleaved
        rows = sorted({min(len(test) - 1, max(0, (j // s) - b0)) for j in (r0, (r0 + r1) // 2, r1 - 1)})
        for c in range(gp.cand_state.shape[1]):
            for i in rows:
                st = int(gp.cand_state[i, c])
                if st < 0:
                    continue
                ref = int(np.searchsorted(offs, st, side="right") - 1)
                p = min(self.lengths[ref] - 1, (st - int(offs[ref])) * s + s // 2)
                hyps.append((ref, p, min(r1 - 1, max(r0, (b0 + i) * s + s // 2))))
        return self._choose(hyps, r0, r1, s)

    # ------------------------------------------------------------------ one chunk

    def search_chunk(self, r0: int, r1: int, windows: Sequence[tuple[int, int, int]]) -> Chunk:
        wins = merge_windows(windows, self.d_max)
        cost = np.empty((r1 - r0, sum(hi - lo for _, lo, hi in wins)), np.int32)
        col = 0
        for ref, lo, hi in wins:
            cost[:, col:col + hi - lo] = self.costs.window(ref, r0, r1, lo, hi)
            col += hi - lo
        lengths = tuple(hi - lo for _, lo, hi in wins)
        gp = search(cost, lengths, d_max=self.d_max, hidden=self.hidden, jump=self.jump, window=self.window,
                    candidates=self.candidates)
        self.stats["nodes"] += cost.size
        self.stats["peak_chunk_cells"] = max(self.stats["peak_chunk_cells"], int(cost.size))
        ref_of = np.repeat([w[0] for w in wins], lengths)
        frame_of = np.concatenate([np.arange(lo, hi) for _, lo, hi in wins])
        ch = Chunk(r0, r1, wins, gp, ref_of, frame_of)
        ch.node = cost  # read for the path's energy, then dropped with the chunk
        return ch

    def lost(self, ch: Chunk, a: int, b: int) -> bool:
        """More than ``lost_hidden`` of the core ``a:b`` is hidden or unsure (its pick beats
        every path that does not match it by less than :data:`UNSURE` z units: the score of
        :mod:`aligner.global_align`): the data no longer tells the hypotheses apart."""
        gp, sl = ch.path, slice(a - ch.r0, b - ch.r0)
        alt = np.minimum(gp.far_marginal[sl], gp.hidden_marginal[sl])
        unsure = (gp.state[sl] < 0) | (alt - gp.value < UNSURE * SCALE)
        return bool(unsure.mean() > self.conf["lost_hidden"])

    # ------------------------------------------------------------------ the run

    def rows(self, start: int, stop: int, warm_up: int = 0, progress: bool = False) -> dict[str, np.ndarray]:
        """The outputs of test frames ``start:stop`` (``start`` a multiple of the chunk):
        the chunks from ``warm_up`` chunks before ``start`` on, only the rows asked kept.
        The chunk grid and the routine relocalisations are the run's (chunk index = frame
        // chunk), so a tile of the run sees the chunks the whole run sees."""
        m, N = self.m, len(self.lengths)
        C, O = self.conf["chunk"], self.conf["overlap"]
        if start % C or not 0 <= start < stop <= m:
            raise BeamError(f"rows {start}:{stop} of a {m}-frame run: need 0 <= start < stop <= m, start a multiple "
                            f"of the chunk ({C})")
        n, K, big = stop - start, self.candidates, np.iinfo(np.int64).max
        out = {k: np.empty(n, np.int64) for k in ("state", "best_state", "best_marg", "far_marg", "hid_marg",
                                                   "node", "chunk_value")}
        out["block_state"], out["block_marg"] = np.full((N, n), -1, np.int64), np.full((N, n), big, np.int64)
        out["cand_state"], out["cand_marg"] = np.full((n, K), -1, np.int64), np.full((n, K), big, np.int64)
        prev: Chunk | None = None
        first = max(0, start - int(warm_up) * C)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=stop - first, desc="beam search", unit="frame", leave=False)
        for a in range(first, stop, C):
            b = min(m, a + C)
            r0, r1 = max(0, a - O), min(m, b + O)
            wins = self.continuation(prev, r0, r0, r1) if prev is not None else []
            fresh = (not wins or (a // C) % self.conf["relocalise_every"] == 0
                     or self.lost(prev, max(prev.r0, a - C), a))
            if fresh:
                wins = wins + self.relocalise(r0, r1)
            ch = self.search_chunk(r0, r1, wins)
            if not fresh and self.lost(ch, a, b):
                ch = self.search_chunk(r0, r1, wins + self.relocalise(r0, r1))
                self.stats["researched"] += 1
            self.stats["chunks"] += 1
            if b > start:
                self._keep(ch, max(a, start), min(b, stop), start, out)
            ch.node = None
            prev = ch
            if bar is not None:
                bar.update(b - a)
        if bar is not None:
            bar.close()
        return out

    def _keep(self, ch: Chunk, a: int, b: int, start: int, out: dict[str, np.ndarray]) -> None:
        gp, i0, i1 = ch.path, a - ch.r0, b - ch.r0
        core = slice(a - start, b - start)
        st = gp.state[i0:i1]
        out["state"][core] = ch.to_global(st, self.offsets)
        out["node"][core] = np.where(st >= 0, ch.node[np.arange(i0, i1), np.maximum(st, 0)], self.hidden)
        out["best_state"][core] = ch.to_global(gp.best_state[i0:i1], self.offsets)
        out["best_marg"][core] = gp.best_marginal[i0:i1]
        out["far_marg"][core] = gp.far_marginal[i0:i1]
        out["hid_marg"][core] = gp.hidden_marginal[i0:i1]
        out["chunk_value"][core] = gp.value
        cs = gp.cand_state[i0:i1]
        out["cand_state"][core] = np.where(cs >= 0, ch.to_global(cs, self.offsets), -1)
        out["cand_marg"][core] = gp.cand_marginal[i0:i1]
        # each reference's best state: the best over its windows (none: -1, the maximum)
        bs, bmg = out["block_state"], out["block_marg"]
        for w, (ref, _, _) in enumerate(ch.windows):
            bm = gp.block_marginal[w, i0:i1]
            better = bm < bmg[ref, core]
            bmg[ref, core] = np.where(better, bm, bmg[ref, core])
            bs[ref, core] = np.where(better, ch.to_global(gp.block_state[w, i0:i1], self.offsets), bs[ref, core])

    def run(self, progress: bool = False) -> BeamPath:
        return finish([self.rows(0, self.m, progress=progress)], self.lengths, self.d_max, self.jump, self.stats)


def finish(parts: Sequence[dict[str, np.ndarray]], lengths: tuple[int, ...], d_max: int, jump: int,
           stats: dict[str, Any]) -> BeamPath:
    """Consecutive :meth:`BeamSearch.rows` outputs -> the run's :class:`BeamPath`: the path's
    energy, and the chunks' min-marginals re-based on it (differences of marginals, the
    confidences, are each chunk's own)."""
    cat = {k: np.concatenate([p[k] for p in parts], axis=1 if k.startswith("block") else 0) for k in parts[0]}
    state = cat["state"]
    value = path_energy_from_nodes(cat["node"], state, lengths, d_max, jump)
    big = np.iinfo(np.int64).max
    shift = value - cat["chunk_value"]

    def rebase(x: np.ndarray, s: np.ndarray) -> np.ndarray:
        return np.where(x == big, big, x + s)

    stats = dict(stats)
    stats["nodes_per_frame"] = stats["nodes"] / len(state)
    return BeamPath(state=state, value=int(value), best_state=cat["best_state"],
                    best_marginal=rebase(cat["best_marg"], shift), far_marginal=rebase(cat["far_marg"], shift),
                    hidden_marginal=rebase(cat["hid_marg"], shift), block_state=cat["block_state"],
                    block_marginal=rebase(cat["block_marg"], shift[None, :]), cand_state=cat["cand_state"],
                    cand_marginal=rebase(cat["cand_marg"], shift[:, None]), stats=stats)


def path_energy_from_nodes(node: np.ndarray, state: np.ndarray, lengths: tuple[int, ...], d_max: int, jump: int) -> int:
    """The model's energy of a path from its node costs (hidden frames' included): the sum
    plus a jump wherever :func:`aligner.global_dp.jump_count` counts one."""
    from .global_dp import jump_count

    return int(node.sum()) + int(jump) * jump_count(lengths, state, d_max)


def beam_search(test_desc: np.ndarray, ref_descs: Sequence[np.ndarray], *, half: int, d_max: int, hidden: int,
                jump: int, window: int, candidates: int, conf: dict[str, Any] | None = None, progress: bool = False,
                tile_frames: int | None = None, executor: Any = None) -> BeamPath:
    """The beam search of the module docstring: the default's model on one run, linear in
    ``m``; with ``tile_frames``, in tiles of the run on ``executor`` (:mod:`aligner.tiles`)."""
    kw = dict(half=half, d_max=d_max, hidden=hidden, jump=jump, window=window, candidates=candidates, conf=conf)
    if tile_frames is not None:
        from .tiles import run_tiles

        return run_tiles(test_desc, ref_descs, kw, int(tile_frames), executor=executor, progress=progress)
    return BeamSearch(test_desc, ref_descs, **kw).run(progress)


__all__ = ["BeamError", "BeamPath", "BeamSearch", "BandCosts", "Run", "beam_search", "merge_windows", "check_conf", "finish",
           "CONFS"]
