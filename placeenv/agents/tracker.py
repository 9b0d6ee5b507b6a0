"""The velocity agent's online tracker: one forward DP per reference, a band while tracking.

:class:`OnlineTracker` runs a step for every reference in one compiled call
(:func:`aligner.online.tracker_step`) on state arrays allocated once per episode;
:class:`LoopTracker` is the same algorithm as a Python loop over
:class:`aligner.online.ForwardChain` objects (the implementation before issue 16's
item 5), kept as the reference the compiled one is tested against bit for bit, and
for ``scripts/bench_env.py``'s before / after rows.
"""
from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from aligner.online import ForwardChain, filter_chain, robust_stats

from ..env import ReferenceMap

#: frames per reference whose costs give each test frame's row statistics (spread evenly)
SAMPLE_FRAMES = 32
#: half-width of the tracked band (reference frames either side of the predicted frame)
BAND_HALF_WIDTH = 10
#: largest advance per test frame (reference frames): speed ratios to about 2 plus jitter
D_MAX = 4
#: the velocity expected before the path says otherwise, and the range an estimate is held to
V_START, V_MIN = 1.0, 0.5
#: a periodic whole-reference check every this many steps (when the agent's option is None)
RELOCALISE_EVERY = 50

#: the last map's arrays, with the map itself and what they were made with: keyed by the
#: object (held here, so no later array can take its id) and by offsets and sample count
_cache: dict[str, Any] = {}


def _map_arrays(stacked: np.ndarray, offsets: np.ndarray, samples: int) -> tuple[np.ndarray, ...]:
    """Unit rows of the map, the row-statistics sample (contiguous) and its frame indices.

    Computed once per map (episodes share the env's map): ``(S_total, D)`` sample rows,
    ``(N, S)`` their map rows, the same count ``S`` per reference so one median serves all.
    """
    from aligner.windows import unit_rows

    # Keyed by id() alone, a map freed and another allocated at its address got the old
    # map's arrays (a test run flaked on it: wrong values, or a descriptor length mismatch).
    offsets = np.asarray(offsets)
    if not (_cache.get("stacked") is stacked and np.array_equal(_cache["offsets"], offsets)
            and _cache["samples"] == samples):
        _cache.clear()
        unit = unit_rows(stacked)
        lengths = np.diff(offsets)
        s = int(min(samples, lengths.min()))
        idx = np.stack([offsets[i] + np.linspace(0, n - 1, s).round().astype(np.int64) for i, n in enumerate(lengths)])
        rows = np.ascontiguousarray(unit[idx.ravel()])
        # every map frame against the sample: how alike a frame is to frames elsewhere
        col_med, col_mad = robust_stats(1.0 - (unit @ rows.T).astype(np.float64), axis=1)
        _cache.update(stacked=stacked, offsets=offsets.copy(), samples=samples,
                      arrays=(unit, rows, idx, col_med, col_mad))
    return _cache["arrays"]


def _sum_in_order(values: list[float]) -> float:
    """The floats added left to right, as the compiled step adds them (Python 3.12's ``sum``
    of floats is compensated, so it would differ from the compiled step in the last bits)."""
    total = 0.0
    for x in values:
        total += x
    return total


class _Tracker:
    """What both trackers hold: the map's arrays, the settings and the buffered window.

    Args:
        map_info: the env's map.
        eta: weight of the velocity prior in normalised units.
        window: steps of path kept: the sequence score, the velocity estimate and a
            relocalisation's frames.
        half_width: the tracked band's half-width.
        relocalise_every: steps between whole-reference checks.
        lost_cost: a reference whose newest frame's normalised cost exceeds this is checked
            at once (None: only by the periodic checks and the beam-edge rule).
        d_max: largest advance per test frame.
        columns: add the per-reference-frame statistics to the z-score (see the agent).
    """

    def __init__(self, map_info: ReferenceMap, eta: float, window: int, half_width: int = BAND_HALF_WIDTH,
                 relocalise_every: int = RELOCALISE_EVERY, lost_cost: float | None = None,
                 d_max: int = D_MAX, columns: bool = True) -> None:
        self.columns = columns
        stacked = map_info.stacked_descriptors()
        self.offsets = np.asarray(map_info.offsets, dtype=np.int64)
        self.lengths = np.diff(self.offsets)
        self.unit, self.sample_rows, self.sample_idx, self.col_med, self.col_mad = _map_arrays(stacked, self.offsets, SAMPLE_FRAMES)
        self.window, self.half_width = window, half_width
        self.relocalise_every, self.lost_cost = relocalise_every, lost_cost
        self.eta = float(eta)
        self.v = np.full(len(self.lengths), V_START)
        self.d_max = d_max
        self._descs: deque[np.ndarray] = deque(maxlen=window)
        self.steps = 0
        self.products = 0  # map rows multiplied (the sample included)
        self.relocalisations = 0  # whole-reference checks run (per reference)

    @staticmethod
    def _unit_query(desc: np.ndarray) -> np.ndarray:
        q = np.asarray(desc, dtype=np.float32)
        return q / max(float(np.sqrt(q @ q)), 1e-30)

    def step(self, desc: np.ndarray) -> dict[str, Any]:  # pragma: no cover - abstract
        """Take the next test descriptor; per reference the answer (``frame``), its window
        score (``cost``), the mode (``modes``: global, track, checked, relocalised) and the
        recent Viterbi path (``paths``)."""
        raise NotImplementedError


class LoopTracker(_Tracker):
    """Per-reference forward DPs over a moving band, relocalised over the whole reference.

    See :class:`placeenv.agents.maxflow.MaxFlowAgent` (``online=True``) for the design; this
    class holds the state of one episode. A Python loop over the references and their
    :class:`aligner.online.ForwardChain` objects (the tracker before the compiled step,
    ``tracker="loop"``); :class:`OnlineTracker` answers the same. Arguments: :class:`_Tracker`.
    """

    def __init__(self, map_info: ReferenceMap, eta: float, window: int, half_width: int = BAND_HALF_WIDTH,
                 relocalise_every: int = RELOCALISE_EVERY, lost_cost: float | None = None,
                 d_max: int = D_MAX, columns: bool = True) -> None:
        super().__init__(map_info, eta, window, half_width, relocalise_every, lost_cost, d_max, columns)
        self.chains = [ForwardChain(int(n), eta, d_max, history=window) for n in self.lengths]

    def _ref_rows(self, i: int, lo: int, hi: int) -> np.ndarray:
        o = int(self.offsets[i])
        return self.unit[o + lo : o + hi]

    def _z(self, cost: np.ndarray, med: Any, mad: Any, row0: int) -> np.ndarray:
        z = (cost - med) / mad
        if self.columns:
            cols = slice(row0, row0 + cost.shape[-1])
            z = z + (cost - self.col_med[cols]) / self.col_mad[cols]
        return z

    def step(self, desc: np.ndarray) -> dict[str, Any]:
        q = self._unit_query(desc)
        self._descs.append(q)
        self.steps += 1
        N = len(self.lengths)
        sample_cost = 1.0 - (self.sample_rows @ q).astype(np.float64).reshape(N, -1)
        self.products += len(self.sample_rows)
        med, mad = robust_stats(sample_cost)
        periodic = self.steps % self.relocalise_every == 0
        frame = np.empty(N, dtype=np.int64)
        score = np.empty(N)
        modes = []
        paths = []
        for i, chain in enumerate(self.chains):
            n = int(self.lengths[i])
            width = min(n, 2 * self.half_width + 1)
            # localising (the first `window` frames): the whole reference; then the band
            # around where the answer's chain goes next
            if not chain.started or chain.steps < self.window:
                lo, hi, mode = 0, n, "global"
            else:
                c = chain.frame + int(round(self.v[i]))
                lo = int(np.clip(c - self.half_width, 0, n - width))
                hi, mode = lo + width, "track"
            cost = 1.0 - (self._ref_rows(i, lo, hi) @ q).astype(np.float64)
            u = self._z(cost, med[i], mad[i], int(self.offsets[i]) + lo)
            self.products += hi - lo
            chain.step(u, lo, self.v[i])
            lost = not np.isfinite(chain.value) or chain.at_edge
            path, costs = chain.path()
            s = _sum_in_order(costs.tolist()) / len(costs)
            # lost by the newest frame's own cost: the window's mean lags a jump by half a window
            if self.lost_cost is not None and costs[-1] > self.lost_cost:
                lost = True
            if mode == "track" and (periodic or lost):
                # "checked": the whole reference was searched and the track kept
                mode = "checked"
                if self._relocalise(i, path, costs):
                    chain, mode = self.chains[i], "relocalised"
                    path, costs = chain.path()
                    s = _sum_in_order(costs.tolist()) / len(costs)
            self.v[i] = self._velocity(path)
            frame[i], score[i] = chain.frame, s
            modes.append(mode)
            paths.append(path)
        return {"frame": frame, "cost": score, "modes": modes, "paths": paths}

    def _velocity(self, path: np.ndarray) -> float:
        """Reference frames per test frame along the recent path: the median of its slopes
        over half the path (robust to one jump), held to ``[V_MIN, d_max - 1]``."""
        k = len(path)
        if k < 3:
            return float(V_START)
        h = k // 2
        p = path.tolist()  # a handful of numbers: plain Python beats numpy's per-call cost
        slopes = sorted((p[j + h] - p[j]) / h for j in range(k - h))
        mid = len(slopes) // 2
        med = slopes[mid] if len(slopes) % 2 else 0.5 * (slopes[mid - 1] + slopes[mid])
        return min(max(med, V_MIN), self.d_max - 1.0)

    def _relocalise(self, i: int, path: np.ndarray, costs: np.ndarray) -> bool:
        """Filter the buffered frames over the whole reference; adopt it if its path is cheaper.

        Both paths are scored on the same frames with the same statistics (the sample's),
        so the comparison is the sequence score of two hypotheses.
        """
        self.relocalisations += 1
        n = int(self.lengths[i])
        W = np.stack(self._descs)  # (k, D) oldest first
        k = len(W)
        cost = 1.0 - (W @ self._ref_rows(i, 0, n).T).astype(np.float64)  # (k, n)
        sample = 1.0 - (W @ self.unit[self.sample_idx[i]].T).astype(np.float64)  # (k, S)
        self.products += k * (n + self.sample_idx.shape[1])
        med, mad = robust_stats(sample)
        u = self._z(cost, med[:, None], mad[:, None], int(self.offsets[i]))
        cand = filter_chain(u, self.v[i], self.chains[i].eta, self.d_max, self.chains[i].d_min, history=self.window)
        _, cand_costs = cand.path(k)
        own = costs[-k:]
        if len(own) == k and cand_costs.mean() >= own.mean():
            return False
        self.chains[i] = cand
        return True


class OnlineTracker(_Tracker):
    """:class:`LoopTracker`'s algorithm, one compiled call per step for all references.

    The same answers, scores, modes and paths bit for bit: the similarities come from the
    same BLAS calls on the same slices (the sample, each reference's band, a check's
    window), and everything after them (row statistics, z-scores, forward step, path,
    velocity, lost rules, a check's candidate chain) runs in
    :func:`aligner.online.tracker_step` / :func:`~aligner.online.tracker_relocalise`,
    which repeat numpy's and Python's arithmetic exactly. State lives in arrays made
    once per episode: per reference the forward values over its beam and a ring of the
    last ``window`` steps' (beam start, back-pointers, unary).
    """

    def __init__(self, map_info: ReferenceMap, eta: float, window: int, half_width: int = BAND_HALF_WIDTH,
                 relocalise_every: int = RELOCALISE_EVERY, lost_cost: float | None = None,
                 d_max: int = D_MAX, columns: bool = True) -> None:
        from aligner.velocity import D_MIN

        super().__init__(map_info, eta, window, half_width, relocalise_every, lost_cost, d_max, columns)
        self.d_min = int(D_MIN)
        N, H = len(self.lengths), window
        n_max = int(self.lengths.max())
        self.S = self.sample_idx.shape[1]
        self._sample_blocks = [self.sample_rows[i * self.S : (i + 1) * self.S] for i in range(N)]
        self._refs = [self.unit[self.offsets[i] : self.offsets[i + 1]] for i in range(N)]
        # chain state (see ForwardChain): forward values minus c_off over the beam c_lo ..
        self.D = np.zeros((N, n_max))
        self.c_lo = np.zeros(N, dtype=np.int64)
        self.c_wid = np.zeros(N, dtype=np.int64)
        self.c_off = np.zeros(N)
        self.c_steps = np.zeros(N, dtype=np.int64)
        # the ring of the last H steps per reference
        self.t_lo = np.zeros((N, H), dtype=np.int64)
        self.t_wid = np.zeros((N, H), dtype=np.int64)
        self.t_back = np.zeros((N, H, n_max), dtype=np.int16)
        self.t_u = np.zeros((N, H, n_max))
        self.t_head = np.full(N, H - 1, dtype=np.int64)
        self.t_count = np.zeros(N, dtype=np.int64)
        # this step's answers and the buffers the kernels write into
        self.frame = np.zeros(N, dtype=np.int64)
        self.score = np.zeros(N)
        self.paths = np.zeros((N, H), dtype=np.int64)
        self.path_costs = np.zeros((N, H))
        self.path_len = np.zeros(N, dtype=np.int64)
        self.check = np.zeros(N, dtype=np.bool_)
        self._lo = np.zeros(N, dtype=np.int64)
        self._wid = np.zeros(N, dtype=np.int64)
        self._mode = np.zeros(N, dtype=np.int64)
        self._bands = np.zeros((N, n_max), dtype=np.float32)
        self._scratch = np.zeros(2 * max(self.S, H, 2))
        self._u = np.zeros(n_max)
        self._back = np.zeros(n_max, dtype=np.int16)
        self._cand = (np.zeros(n_max), np.zeros((H, n_max), dtype=np.int16), np.zeros((H, n_max)),
                      np.zeros(H, dtype=np.int64), np.zeros(H))
        self._lost = np.nan if lost_cost is None else float(lost_cost)
        self._width = [min(int(n), 2 * half_width + 1) for n in self.lengths]
        self._n = [int(n) for n in self.lengths]

    def step(self, desc: np.ndarray) -> dict[str, Any]:
        from aligner.online import MODES, OnlineError, tracker_relocalise, tracker_step

        q = self._unit_query(desc)
        self._descs.append(q)
        self.steps += 1
        sims_s = self.sample_rows @ q
        self.products += len(self.sample_rows)
        frame, v, steps, window, hw = self.frame.tolist(), self.v.tolist(), self.c_steps.tolist(), self.window, self.half_width
        for i, ref in enumerate(self._refs):
            n = self._n[i]
            if steps[i] < window:  # localising: the whole reference (ForwardChain.steps 0 = not started)
                lo, width, mode = 0, n, 0
            else:
                width = self._width[i]
                lo, mode = min(max(frame[i] + int(round(v[i])) - hw, 0), n - width), 1
            self._lo[i], self._wid[i], self._mode[i] = lo, width, mode
            np.matmul(ref[lo : lo + width], q, out=self._bands[i, :width])
            self.products += width
        periodic = self.steps % self.relocalise_every == 0
        bad = tracker_step(sims_s, self.S, self._bands, self._lo, self._wid, self._mode, self.col_med, self.col_mad,
                           self.offsets, self.columns, self.eta, self.d_min, self.d_max, self._lost, periodic,
                           float(V_START), float(V_MIN), self.v, self.D, self.c_lo, self.c_wid, self.c_off,
                           self.c_steps, self.t_lo, self.t_wid, self.t_back, self.t_u, self.t_head, self.t_count,
                           self.frame, self.score, self.paths, self.path_costs, self.path_len, self.check,
                           self._scratch, self._u, self._back)
        if bad >= 0:
            raise OnlineError(f"unary of reference {bad} has NaN entries")
        modes = [MODES[m] for m in self._mode.tolist()]
        for i in np.flatnonzero(self.check).tolist() if self.check.any() else ():
            # a whole-reference check: the buffered window frames over reference i
            self.relocalisations += 1
            W = np.stack(self._descs)  # (k, D) oldest first
            cost = 1.0 - (W @ self._refs[i].T).astype(np.float64)  # (k, n)
            sample = 1.0 - (W @ self._sample_blocks[i].T).astype(np.float64)  # (k, S)
            self.products += len(W) * (self._n[i] + self.S)
            got = tracker_relocalise(i, cost, sample, self.col_med, self.col_mad, self.offsets, self.columns,
                                     self.eta, self.d_min, self.d_max, float(V_START), float(V_MIN), self.v, self.D,
                                     self.c_lo, self.c_wid, self.c_off, self.c_steps, self.t_lo, self.t_wid,
                                     self.t_back, self.t_u, self.t_head, self.t_count, self.frame, self.score,
                                     self.paths, self.path_costs, self.path_len, self._scratch, *self._cand)
            if got < 0:
                raise OnlineError(f"unary of reference {i} has NaN entries")
            modes[i] = MODES[3 if got else 2]
        lens = self.path_len.tolist()
        return {"frame": self.frame.copy(), "cost": self.score.copy(), "modes": modes,
                "paths": [self.paths[i, :k].copy() for i, k in enumerate(lens)]}
