"""The paper's max-flow alignment run online: a sliding window of the last w test frames."""
from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from ..env import ReferenceMap, match_action
from .base import Agent
from .tracker import BAND_HALF_WIDTH, RELOCALISE_EVERY

#: the velocity formulation's eta online (normalised units; see the class docstring)
VELOCITY_ETA = 1.0
#: the online tracker's implementations: one compiled call per step (default), or the
#: Python loop over references it replaced (the same answers bit for bit; kept to test
#: and time the compiled one against)
TRACKERS = ("compiled", "loop")
#: where the graph search's similarities come from: "block" computes only the frames a
#: tracked window can reach (the whole map only for a global search), "map" multiplies
#: the whole map every step (the reference the block search is tested against)
SIMILARITIES = ("block", "map")


#: map rows per block of the block search (at most; see :func:`block_edges`)
BLOCK_ROWS = 32


def block_edges(stacked: np.ndarray, block_rows: int = BLOCK_ROWS) -> np.ndarray | None:
    """Row boundaries of map blocks whose products give the whole-map product's bits, or None.

    BLAS (OpenBLAS's sgemv) sums each row's dot product in an order set by where the row
    falls in the kernel's groups of 4-8 rows, and each thread starts its own groups: a
    slice of the map gives the whole-map product's bits only when it starts on a group of
    the whole-map call. Kernels do not branch on values, so probes show the groups: from
    each boundary, the block is the longest slice (at most ``block_rows``) whose product
    equals the whole map's for two random probes. None if none does (a single row that
    differs), and the block search then falls back to the whole map.
    """
    rng = np.random.default_rng(0)
    probes = [rng.standard_normal(stacked.shape[1]).astype(np.float32) for _ in range(2)]
    full = [stacked @ p for p in probes]
    n = len(stacked)
    edges = [0]
    while edges[-1] < n:
        x = edges[-1]
        for y in range(min(n, x + block_rows), x, -1):
            if all(np.array_equal(stacked[x:y] @ p, f[x:y]) for p, f in zip(probes, full)):
                break
        else:
            return None
        edges.append(y)
    return np.asarray(edges, dtype=np.int64)


class WindowSimilarities:
    """Cosine similarities of the window's test frames to the map, computed where asked.

    One row per window frame (oldest first) over every map frame, filled by blocks of at
    most :data:`BLOCK_ROWS` map rows; entries not computed are NaN, so a cost volume that
    read one would fail :func:`aligner.align.align_costs`' finiteness check, never use it.

    While tracking only the blocks around the window's centres are needed
    (:meth:`ensure_block`); a global search needs the whole map (:meth:`ensure_all`).
    Every value is the one the whole-map product ``stacked @ descriptor`` gives, bit for
    bit: blocks are the slices :func:`block_edges` found to sum as the whole map does (if
    it finds none, or with ``whole_map=True``, every frame gets the whole-map product when
    it arrives, as before the block search).
    """

    #: the last map's blocks (found once per map), with the map itself: keyed by the object
    #: (held, so no later array can take its id; keyed by id() alone, a map allocated where
    #: a freed one was got the freed map's blocks)
    _edges: dict[str, Any] = {}

    def __init__(self, stacked: np.ndarray, offsets: np.ndarray, window: int, whole_map: bool = False) -> None:
        self.stacked = stacked
        self.offsets = np.asarray(offsets, dtype=np.int64)
        self.lengths = np.diff(self.offsets)
        if not whole_map and self._edges.get("stacked") is not stacked:
            self._edges.clear()
            self._edges.update(stacked=stacked, edges=block_edges(stacked))
        self.edges = None if whole_map else self._edges["edges"]
        self.whole_map = self.edges is None
        total = int(self.offsets[-1])
        self._sims = np.full((window, total), np.nan, dtype=np.float32)
        self._descs: deque[np.ndarray] = deque(maxlen=window)  # the window's descriptors, oldest first
        self._done = np.zeros((window, 1 if self.edges is None else len(self.edges) - 1), dtype=bool)  # blocks computed
        self.count = 0  # frames in the window
        self.products = 0  # map rows multiplied so far (what the block search saves)

    @property
    def rows(self) -> np.ndarray:
        """``(count, total)`` similarities, oldest window frame first."""
        return self._sims[len(self._sims) - self.count :]

    def push(self, desc: np.ndarray, whole_row: bool = False) -> None:
        """A new test frame enters the window (the oldest leaves once it is full);
        ``whole_row``: it will join a global search, so its whole row now (blocks first
        would be spent twice)."""
        self._sims[:-1] = self._sims[1:]
        self._done[:-1] = self._done[1:]
        self._sims[-1] = np.nan
        self._done[-1] = False
        self._descs.append(desc)
        self.count = min(self.count + 1, len(self._sims))
        if self.whole_map:
            self.ensure_all()
        elif whole_row:
            need = np.zeros((self.count, self._done.shape[1]), dtype=bool)
            need[-1] = True
            self._fill(need)

    def _fill(self, need: np.ndarray) -> None:
        """Compute the blocks ``need`` ``(count, blocks)`` marks that are not done yet."""
        w0 = len(self._sims) - self.count
        todo = need & ~self._done[w0:]
        n, edges = len(self.stacked), self.edges
        for j in np.flatnonzero(todo.any(axis=1)):
            row, desc = w0 + j, self._descs[j]
            if edges is None or 2 * todo[j].sum() > len(todo[j]):
                # most of the map: the whole-map product (the same bits as the blocks done)
                self._sims[row] = self.stacked @ desc
                self.products += n
                self._done[row] = True
                continue
            for b in np.flatnonzero(todo[j]):
                x, y = int(edges[b]), int(edges[b + 1])
                self._sims[row, x:y] = self.stacked[x:y] @ desc
                self.products += y - x
        self._done[w0:] |= need

    def ensure_all(self) -> None:
        """Every window frame's whole row."""
        self._fill(np.ones((self.count, self._done.shape[1]), dtype=bool))

    def ensure_block(self, centre: np.ndarray, k_max: int) -> None:
        """The frames ``centre[i] + j + k`` (``|k| <= k_max``) of window frame ``j`` in reference ``i``."""
        if self.edges is None:
            return self.ensure_all()
        j = np.arange(self.count)[:, None]
        c = np.asarray(centre, dtype=np.int64)[None, :] + j
        lo = self.offsets[:-1] + np.clip(c - k_max, 0, self.lengths)  # (count, N) map rows [lo, hi)
        hi = self.offsets[:-1] + np.clip(c + k_max + 1, 0, self.lengths)
        first = np.searchsorted(self.edges, lo, side="right") - 1  # blocks [first, last) hold [lo, hi)
        last = np.searchsorted(self.edges, hi, side="left")
        blocks = np.arange(self._done.shape[1])
        need = ((blocks >= first[..., None]) & (blocks < last[..., None]) & (hi > lo)[..., None]).any(axis=1)
        self._fill(need)


def windowed_cost_volume(rows: np.ndarray, offsets: np.ndarray, refs: list[int], centre: np.ndarray,
                         k_max: int) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (1)'s cost volume for a window of test frames around chosen centres.

    Node ``(i, j, k)`` means "window frame ``j`` matches reference ``refs[i]``'s frame
    ``centre[i] + j + k``" (the paper's node with its diagonal moved to ``centre[i]``):
    ``C[i, j, k + k_max] = 1 - cos``; frames outside the reference get the worst cosine
    distance, 2 (:data:`aligner.costs.OUTSIDE_COST`), as in the aligner.

    Args:
        rows: ``(w, total)`` cosine similarities of the window's frames (oldest first)
            to every map frame (only the frames the volume reaches are read).
        offsets: ``(n_ref + 1,)`` first map row of each reference (and the total).
        refs: the references of the volume, in its order.
        centre: ``(len(refs),)`` int, the reference frame that window frame 0 is centred on.
        k_max: half-width of the search.

    Returns:
        ``(C, frames)``: ``(N, w, K)`` float64 costs and ``(N, w, K)`` int reference frames.
    """
    from aligner.costs import OUTSIDE_COST

    w = rows.shape[0]
    K = 2 * k_max + 1
    grid = np.arange(w)[:, None] + (np.arange(K) - k_max)[None, :]  # (w, K) offset from centre
    frames = np.asarray(centre, dtype=np.int64)[:, None, None] + grid[None]
    start = np.asarray(offsets)[refs][:, None, None]
    n = (np.asarray(offsets)[np.asarray(refs) + 1])[:, None, None] - start
    inside = (frames >= 0) & (frames < n)
    # one gather for every reference; cosines as float32, like the product that made them
    vals = rows[np.arange(w)[None, :, None], start + np.clip(frames, 0, n - 1)]
    C = np.where(inside, 1.0 - np.clip(vals, -1.0, 1.0), OUTSIDE_COST).astype(np.float64)
    return C, frames


class MaxFlowAgent(Agent):
    """The multi-sequence max-flow aligner (Hafez, Agarwal, Jawahar) run online.

    Every step the last ``window`` test descriptors (the newest is the frame to answer)
    are aligned to all references at once with the paper's 3D flow network
    (eqs. 2-5: shift edges ``(c(u) + c(v)) / 2``, occlusion edges ``eta`` times that)
    through :func:`aligner.align.align_costs` (network, solver, IV-D's surface).

    Defaults: ``formulation="exact"``, ``eta=0.05``, not the paper's directed graph and
    0.01. Online, the frame to answer is the window's leading edge, and in the paper's
    graph a rise of the surface along ``+j`` is free (its smoothing is one-sided): the
    newest frame may jump ahead at no cost. Measured on the "demo" scenario, night test
    against the day reference, 3 m tolerance, window 10: precision 0.77 with the
    paper's graph at eta 0.01 (worse than single-frame nearest neighbour, 0.88), 0.95
    with the exact graph at 0.05 (0.86 at eta 0, 0.87 with window 1, 0.90 with 3).
    Pass ``formulation="paper", eta=0.01`` for the paper's setting. The answer is the newest frame's global best
    match, lowest local cost over references; its cost is the score eq. (8) thresholds
    and the confidence is ``1 - cost``. With ``max_cost`` set the agent abstains (still
    naming its guess) above it.

    Where the window looks (a desynchronised test run has reference frame index !=
    test frame index, so the paper's diagonal ``j + k`` around the test index means
    nothing online):

    - ``global``: each reference is aligned on its own (``N = 1`` networks, exact by
      the aligner's DP solver), its diagonal placed so that ``[-k_max, k_max]`` covers
      all its frames from every window frame. Needs no history; ``w (m_i + 2w)`` nodes
      per reference. Not one joint network: with no idea yet where the test is, the
      same ``k`` in two references of different speed profiles shows different places,
      and the inter-reference occlusion edges would pull their matches together
      (measured: precision fell below single-frame matching).
    - ``track`` (default): after a confident global start, each reference's diagonal is
      centred on where its previous match predicts the newest frame (previous match +
      the reference's estimated frames per test frame), with ``k_max = track_k_max``
      (default ``window + 5``: a full stop during the window moves the match by
      ``window`` frames off the slope-1 diagonal). Same-``k`` nodes of neighbouring
      references then show the same predicted place, which is what the paper's
      inter-reference occlusion edges assume. Every ``relocalise_every`` steps, and
      whenever the tracked cost exceeds ``lost_cost``, a global search runs too and
      wins if its newest-frame cost is lower.

    Similarities (``similarities="block"``, :class:`WindowSimilarities`): a tracked step
    multiplies only the map blocks its window can reach; the whole map is multiplied
    for a global search, for each window frame that lacks it. When every frame joins a
    global search anyway (``relocalise_every <= window``, the default, or
    ``search="global"``) each frame's whole row is computed on arrival, as before; with
    rarer checks the saving grows with ``relocalise_every / window``. The answers are
    those of ``similarities="map"`` (the whole map every step) bit for bit.

    Default ``formulation="velocity"`` with ``online=True``: the tracker of
    :class:`placeenv.agents.tracker.OnlineTracker`, one velocity-prior chain per
    reference (:mod:`aligner.velocity`'s energy) solved online by the forward DP of
    :mod:`aligner.online`, carried from step to step:

    - **State**: per reference, forward values over a beam of reference frames and the
      last ``window`` steps' back-pointers. The answer for the newest frame is the
      filtering argmin (no lag), i.e. the last label of the offline chain optimum over
      the frames seen (exact while the beam holds every frame the optimum uses).
    - **Prior**: ``eta |d - v|``, advance ``0 <= d <= 4`` (monotone; speed ratios to ~2
      plus jitter); ``v`` is the median slope over half the recent Viterbi path, held to
      ``[0.5, 3]`` (a stuck chain realises ``v = 0``, which makes standing still cheaper
      still: on the demo night vs day a floor of 0.25 gave precision 0.61, 0.5 0.64).
    - **Costs**: ``1 - cos`` as robust z-scores: per test frame, median and MAD over 32
      frames spread over each reference (a fixed sample, so a tracked band and a whole
      reference are on one scale); plus per reference frame, statistics of its cost
      to that sample precomputed once per map in ``reset()`` (a "hub" frame that looks like
      every frame gains nothing: without them the chain parked on one hub of the demo's day
      run, precision 0.10 instead of 0.61).
    - **Search**: the first ``window`` frames of an episode search each whole reference;
      then only a band of ``2 track_k_max + 1`` frames (default 21) around the answer plus
      ``v`` is multiplied (no whole-map product while tracking: see
      ``self._tracker.products``). A **check** filters the buffered window frames over
      the whole reference (one matrix product) every ``relocalise_every`` steps (default
      50), and at once when the answer sits on the band's edge or its normalised cost
      exceeds ``lost_cost``; the check's chain replaces the track if its path over the
      window is cheaper (``mode`` "relocalised", else "checked").
    - **Answer**: the reference whose Viterbi path over the last ``window`` frames has
      the lowest mean normalised cost ``z`` (a sequence score, as the offline pick's),
      confidence ``1 / (1 + e^z)``; ``max_cost`` thresholds ``z``.
    - **Step** (``tracker="compiled"``, default): per test frame three kinds of BLAS
      product (the sample, each reference's band, a check's window over a reference) and
      one compiled call for everything else, all references at once
      (:func:`aligner.online.tracker_step`); ``tracker="loop"`` is the Python loop over
      references it replaced (:class:`placeenv.agents.tracker.LoopTracker`), kept as the
      reference: the same answers and confidences bit for bit, about 2.5x slower per step.

    ``online=False`` keeps the window path (before issue 16's item 5): every step the
    window is aligned to each whole reference by :func:`aligner.velocity_align.match_reference`
    and the newest frame's lowest normalised cost answers. ``eta`` is the normalised weight
    (default 1.0; ``"auto"`` only with the window path). ``formulation="exact"`` /
    ``"paper"`` run the graph search above.
    """

    name = "maxflow"

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        return {
            "window": 10,
            "eta": None,
            "formulation": "velocity",
            "solver": "auto",
            "search": "track",
            "track_k_max": None,
            "relocalise_every": None,
            "lost_cost": None,
            "max_cost": None,
            "similarities": "block",
            "online": True,
            "tracker": "compiled",
        }

    def __init__(self, config: dict[str, Any] | None = None) -> None:
        super().__init__(config)
        c = self.config
        from aligner.network import check_eta, check_formulation
        from aligner.solvers import check_solver

        if isinstance(c["window"], bool) or not isinstance(c["window"], int) or c["window"] < 1:
            raise ValueError(f"agent 'maxflow': window must be a positive integer, got {c['window']!r}")
        if c["search"] not in ("track", "global"):
            raise ValueError(f"agent 'maxflow': search must be 'track' or 'global', got {c['search']!r}")
        if c["track_k_max"] is not None and (not isinstance(c["track_k_max"], int) or c["track_k_max"] < 1):
            raise ValueError(f"agent 'maxflow': track_k_max must be a positive integer or None, got {c['track_k_max']!r}")
        if c["similarities"] not in SIMILARITIES:
            raise ValueError(f"agent 'maxflow': similarities must be one of {', '.join(SIMILARITIES)}, got {c['similarities']!r}")
        if c["relocalise_every"] is None:
            # a check multiplies the whole map for every buffered frame: rare while tracking online
            c["relocalise_every"] = RELOCALISE_EVERY if c["formulation"] == "velocity" and c["online"] else 10
        if isinstance(c["relocalise_every"], bool) or not isinstance(c["relocalise_every"], int) or c["relocalise_every"] < 1:
            raise ValueError(f"agent 'maxflow': relocalise_every must be a positive integer or None, got {c['relocalise_every']!r}")
        if c["tracker"] not in TRACKERS:
            raise ValueError(f"agent 'maxflow': tracker must be one of {', '.join(TRACKERS)}, got {c['tracker']!r}")
        if not isinstance(c["online"], bool):
            raise ValueError(f"agent 'maxflow': online must be True or False, got {c['online']!r}")
        if c["online"] and c["eta"] == "auto":
            raise ValueError("agent 'maxflow': eta='auto' needs the window path (online=False): "
                             "held-out selection has no frames to hold out online")
        if c["formulation"] == "velocity":
            if c["eta"] is None:
                c["eta"] = VELOCITY_ETA
            if c["eta"] != "auto":
                check_eta(c["eta"])
        else:
            if c["eta"] is None:
                c["eta"] = 0.05
            check_eta(c["eta"])
            check_formulation(c["formulation"])
        check_solver(c["solver"])
        online = c["formulation"] == "velocity" and c["online"]
        self.track_k_max = int(c["track_k_max"] or (BAND_HALF_WIDTH if online else c["window"] + 5))

    def reset(self, map_info: ReferenceMap, info: dict[str, Any] | None = None) -> None:
        super().reset(map_info, info)
        self._stacked = map_info.stacked_descriptors()
        self._offsets = map_info.offsets
        self._lengths = np.asarray(map_info.lengths, dtype=np.int64)
        c = self.config
        if c["formulation"] != "velocity":
            # the window frames' similarities to the map, computed only where a search looks;
            # when every frame joins a global search anyway (a periodic one at least once in
            # any `window` steps), its whole row on arrival costs least: blocks first would
            # be spent twice
            every_frame_global = c["search"] == "global" or c["relocalise_every"] <= c["window"]
            self._sims = WindowSimilarities(self._stacked, self._offsets, c["window"],
                                            whole_map=c["similarities"] == "map" or every_frame_global)
        self._pred: np.ndarray | None = None  # per reference: predicted frame of the next test frame
        self._descs: deque[np.ndarray] = deque(maxlen=self.config["window"])
        if c["formulation"] == "velocity" and c["online"]:
            from .tracker import LoopTracker, OnlineTracker

            tracker = OnlineTracker if c["tracker"] == "compiled" else LoopTracker
            self._tracker = tracker(map_info, float(c["eta"]), c["window"], self.track_k_max,
                                          c["relocalise_every"], c["lost_cost"])
        elif c["formulation"] == "velocity":
            from aligner.windows import unit_rows

            off = self._offsets
            self._refs_unit = [unit_rows(self._stacked[off[i] : off[i + 1]]) for i in range(len(self._lengths))]
        self._steps = 0
        self.last: dict[str, Any] = {}

    # -- one alignment
    def _align(self, centre: np.ndarray, k_max: int, refs: list[int] | None = None) -> dict[str, np.ndarray]:
        """Align the window to ``refs`` (default all, one joint network) around ``centre``.

        Returns per reference: ``frame`` and ``cost`` of the newest window frame (-1 / inf
        if its match falls outside the reference), ``path`` ``(w,)`` the surface's frames
        over the window and ``window_cost`` the mean cost along it.
        """
        from aligner.align import align_costs

        refs = list(range(len(self._lengths))) if refs is None else refs
        lengths = self._lengths[refs]
        # (w, sum m_i) similarities; NaN where no search of this step looks
        C, frames = windowed_cost_volume(self._sims.rows, self._offsets, refs, centre, k_max)
        c = self.config
        alignment = align_costs(C, eta=c["eta"], formulation=c["formulation"], solver=c["solver"])
        # the aligner gives IV-D's chosen shift k* per column; the frame it stands for is
        # ours to map back, because our diagonals are moved (see windowed_cost_volume)
        level = alignment.shift + k_max  # (n, w)
        path = np.take_along_axis(frames, level[..., None], axis=-1)[..., 0]
        path_cost = np.take_along_axis(C, level[..., None], axis=-1)[..., 0]
        inside = (path[:, -1] >= 0) & (path[:, -1] < lengths)
        return {
            "frame": np.where(inside, path[:, -1], -1),
            "cost": np.where(inside, path_cost[:, -1], np.inf),
            "path": path,
            "window_cost": path_cost.mean(axis=1),
        }

    def _global(self) -> dict[str, np.ndarray]:
        w = self._sims.count
        self._sims.ensure_all()
        parts = []
        for i in range(len(self._lengths)):
            n = int(self._lengths[i])
            mid = (n - 1) // 2
            # the newest window frame (j = w - 1) is centred on the reference's middle;
            # k_max reaches both of its ends from every window frame
            k_max = max(1, mid + w, n - 1 - mid + w)
            parts.append(self._align(np.array([mid - (w - 1)]), k_max, refs=[i]))
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def _tracked(self) -> dict[str, np.ndarray]:
        w = self._sims.count
        centre = self._pred - (w - 1)
        self._sims.ensure_block(centre, self.track_k_max)
        return self._align(centre, self.track_k_max)

    def _act_velocity(self, obs: np.ndarray) -> dict[str, Any]:
        from aligner.velocity_align import match_reference
        from aligner.windows import unit_rows

        self._descs.append(np.asarray(self.describe(obs), dtype=np.float32))
        window = unit_rows(np.stack(self._descs))
        ms = [match_reference(window, r, eta=self.config["eta"]) for r in self._refs_unit]
        z = np.array([x.z[-1] for x in ms])
        ref = int(np.argmin(z))
        self.last = {"mode": "velocity", "frame": np.array([x.frame[-1] for x in ms]), "cost": z,
                     "path": np.stack([x.frame for x in ms])}
        return self._velocity_action(ref, int(ms[ref].frame[-1]), float(z[ref]))

    def _act_online(self, obs: np.ndarray) -> dict[str, Any]:
        res = self._tracker.step(self.describe(obs))
        score = res["cost"]
        ref = int(np.argmin(score))
        self.last = {"mode": res["modes"][ref], **res}
        return self._velocity_action(ref, int(res["frame"][ref]), float(score[ref]))

    def _velocity_action(self, ref: int, frame: int, z: float) -> dict[str, Any]:
        if not math.isfinite(z):
            return {"abstain": 1}
        max_cost = self.config["max_cost"]
        # a logistic of -z: in [0, 1] as the action space wants, and monotone, so the PR
        # curve ranks answers exactly as the normalised costs do (clipped in Python: np.clip
        # on one number cost a twentieth of a tracked step)
        confidence = float(1.0 / (1.0 + np.exp(min(max(z, -50.0), 50.0))))
        return match_action(ref, frame, confidence, abstain=max_cost is not None and z > max_cost)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> dict[str, Any]:
        if self.config["formulation"] == "velocity":
            return self._act_online(obs) if self.config["online"] else self._act_velocity(obs)
        c = self.config
        step, w, every = self._steps + 1, c["window"], c["relocalise_every"]
        # a frame joins a global search if one is due while it is in the window (the
        # window filling, or a periodic check); lost-track checks cannot be foreseen
        self._sims.push(self.describe(obs), whole_row=step <= w or -(-step // every) * every <= step + w - 1)
        self._steps += 1
        full = self._sims.count == c["window"]
        if c["search"] == "global" or self._pred is None or not full:
            res, mode = self._global(), "global"
        else:
            res, mode = self._tracked(), "track"
            lost = c["lost_cost"] is not None and np.min(res["cost"]) > c["lost_cost"]
            if lost or self._steps % c["relocalise_every"] == 0:
                # judged over the whole window, not one frame: a single frame's cost is
                # what is ambiguous in the first place
                g = self._global()
                if np.min(g["window_cost"]) < np.min(res["window_cost"]):
                    res, mode = g, "relocalised"
        if c["search"] == "track" and full:
            self._update_track(res)
        cost = res["cost"]
        ref = int(np.argmin(cost))
        best = float(cost[ref])
        self.last = {"mode": mode, **res}
        if not np.isfinite(best):  # nothing inside any reference: abstain without a guess
            return {"abstain": 1}
        max_cost = c["max_cost"]
        return match_action(ref, int(res["frame"][ref]), 1.0 - best, abstain=max_cost is not None and best > max_cost)

    def _update_track(self, res: dict[str, np.ndarray]) -> None:
        """Predict each reference's frame for the next test frame from this window's path."""
        path = res["path"].astype(np.float64)
        # frames per test frame along the matched path (median step: robust to one jump)
        speed = np.clip(np.median(np.diff(path, axis=1), axis=1), 0.0, 3.0) if path.shape[1] > 1 else np.ones(len(path))
        pred = np.round(path[:, -1] + speed).astype(np.int64)
        self._pred = np.clip(pred, 0, self._lengths - 1)
