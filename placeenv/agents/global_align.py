"""The project's default alignment (the global formulation) run online, frame by frame."""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..env import ReferenceMap, match_action
from .base import Agent


def _number(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating)) and math.isfinite(value)


class GlobalAlignAgent(Agent):
    """The default offline alignment (:func:`aligner.global_align.align_global`) made causal.

    ## Observation

    Either kind: the test frame's descriptor (``obs_type="descriptor"``) or its image
    (``"image"``, described with the map's extractor). The descriptor is the map's, i.e.
    the env's ``descriptor`` key, whose default ``"hog"`` is the offline default's
    (:data:`aligner.global_align.DEFAULT_DESCRIPTOR`): one default descriptor offline and
    online (issue 24 item 6; a test checks the two names agree).

    ## What it computes

    - ``reset``: each reference's rows centred by their own mean and made unit
      (:func:`aligner.sequence_costs.centred_unit`, as offline), kept for the episode.
    - Each step, once, on the new frame's arrival: its descriptor minus the running mean of
      the test frames seen so far in the episode (the new one included; offline the whole
      run's mean is subtracted, which an online agent cannot know yet), made unit; then its
      row of node costs against every reference (:func:`aligner.sequence_costs.node_costs`:
      the robust z-score of ``1 - cos`` along that one row, integers at ``SCALE`` 64; a
      row's z-scores depend only on its own test frame and the reference, so computing one
      row at a time is what the offline matrix holds row by row). The row is kept, never
      recomputed, in a window of the last ``window`` rows. (The first frame centred by its
      own mean is all zeros: its row is the background, 0, and the hidden state wins.)
    - Then, over the window: the sequence filter per reference
      (:func:`aligner.sequence_costs.sequence_filter`, lines of half-length
      :func:`aligner.global_align.line_half_length` of the window and the references, the
      references side by side as offline) and the exact whole-map search
      (:func:`aligner.global_dp.search`: advances ``0 .. D_MAX``, jumps at ``jump_cost``, the
      hidden "no match" state at ``hidden_cost``, free start and end). At the newest frame
      a line can only run back (the filter takes lines with ``half + 1`` taps inside the
      window), which is what the offline search sees at a run's last frame.

    ## What it answers

    The optimum path's state at the window's last frame (the newest test frame): its
    reference and frame (from the map's offsets). ``score`` (z units, lower is surer) is the
    offline one at that frame: matched, the optimum minus the cheapest path that does not
    match this frame within ``TOLERANCE`` (2) frames of the pick (it goes hidden, or
    elsewhere); hidden, the cheapest path through a match minus the optimum (>= 0).
    Confidence ``1 / (1 + exp(score))``: in [0, 1], decreasing in the score, so the PR curve
    ranks answers exactly as the score does (the max-flow agent's logistic of its ``z``). At
    the newest frame the cheapest other path differs from the optimum there alone (moves into
    and out of hidden are free), so the score is one frame's margin in z units, mostly within
    +-(``Z_CLIP`` 8 + 1): no confidence of it saturates in the action's float32.

    ## When it abstains

    When the optimum path is in the hidden state at the newest frame (no line in reach
    stands out of its frames' background by more than ``-hidden_cost``); the action still
    names the best match state by min-marginal as its guess, which the PR curve scores.
    With ``max_score`` set it abstains also when a matched frame's score is above it.

    ## Configuration (:meth:`default_config`)

    | key | default | meaning |
    |---|---|---|
    | ``window`` | 81 | test frames the search runs over (the newest last). 81 = ``4 * 20 + 1``: line_half_length caps the half-length at a quarter of the shorter run, and 81 is the shortest window where that cap is the default 20 (a shorter window shrinks the lines, as it does offline on a short run) |
    | ``half_length`` | ``HALF_LENGTH`` (20) | the lines' half-length before that cap |
    | ``hidden_cost`` | ``HIDDEN_COST`` (-1.0) | the hidden state's cost per frame, z units |
    | ``jump_cost`` | ``JUMP_COST`` (2.0) | a jump's cost, z units |
    | ``max_score`` | None | abstain also above this score (None: only when hidden) |

    Bad values raise ``ValueError`` naming the key, when the agent is made.

    ## Cost per step

    One row of products against the whole map (``O(S D)``, ``S`` map frames, ``D``
    descriptor components), the line filter over ``window x S`` node costs (``O(window S)``
    per slope) and the exact search over them (``O(window S D_MAX)``); memory
    ``O(window S)``. The window's filter and search are redone every step (a new frame
    changes the lines of the last ``half`` rows and the optimum everywhere).
    """

    name = "global"

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        from aligner.global_align import HIDDEN_COST, JUMP_COST
        from aligner.sequence_costs import HALF_LENGTH

        return {"window": 4 * HALF_LENGTH + 1, "half_length": HALF_LENGTH, "hidden_cost": HIDDEN_COST,
                "jump_cost": JUMP_COST, "max_score": None}

    def __init__(self, config: dict[str, Any] | None = None) -> None:
        super().__init__(config)
        c = self.config
        for key, low in (("window", 1), ("half_length", 0)):
            v = c[key]
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ValueError(f"agent 'global': {key} must be an integer >= {low}, got {v!r}")
        for key in ("hidden_cost", "jump_cost"):
            if not _number(c[key]):
                raise ValueError(f"agent 'global': {key} must be a finite number (z units), got {c[key]!r}")
        if c["jump_cost"] < 0:
            raise ValueError(f"agent 'global': jump_cost must be >= 0 (a negative jump makes jumping pay), got {c['jump_cost']!r}")
        if c["max_score"] is not None and not _number(c["max_score"]):
            raise ValueError(f"agent 'global': max_score must be None or a finite number, got {c['max_score']!r}")

    def reset(self, map_info: ReferenceMap, info: dict[str, Any] | None = None) -> None:
        super().reset(map_info, info)
        from aligner.sequence_costs import SCALE, centred_unit

        self._lengths = tuple(int(n) for n in map_info.lengths)
        self._offsets = np.asarray(map_info.offsets, dtype=np.int64)
        self._refs = [centred_unit(d, f"reference {name!r}", np.float32)
                      for d, name in zip(map_info.descriptors, map_info.names)]
        self._hidden = int(round(float(self.config["hidden_cost"]) * SCALE))
        self._jump = int(round(float(self.config["jump_cost"]) * SCALE))
        # per episode: the running sum of the test descriptors, and the last `window` z rows
        self._sum = np.zeros(map_info.descriptor_dim, np.float64)
        self._seen = 0
        self._rows = np.zeros((int(self.config["window"]), sum(self._lengths)), np.int32)
        self._count = 0
        self.last: dict[str, Any] = {}

    def _centred(self, desc: np.ndarray) -> np.ndarray:
        """The new frame minus the running mean of the episode's frames so far, made unit (float32)."""
        x = np.asarray(desc, dtype=np.float64)
        if x.shape != self._sum.shape or not np.isfinite(x).all():
            raise ValueError(f"agent 'global': the observation's descriptor must be {self._sum.shape[0]} finite "
                             f"numbers (the map's), got shape {x.shape}")
        self._sum += x
        self._seen += 1
        b = x - self._sum / self._seen
        norm = float(np.linalg.norm(b))
        return (b / norm if norm > 1e-12 else np.zeros_like(b)).astype(np.float32)[None, :]

    def window_costs(self) -> np.ndarray:
        """``(count, S)`` int32 sequence costs of the window's rows (oldest first), the
        references side by side (what :func:`aligner.global_align.global_costs` holds offline)."""
        from aligner.global_align import line_half_length
        from aligner.sequence_costs import SLOPES, sequence_filter

        rows = self._rows[len(self._rows) - self._count:]
        half = line_half_length(self._count, self._lengths, int(self.config["half_length"]))
        off = self._offsets
        # filtered in place over a copy: the kept z rows are never overwritten
        parts = [sequence_filter(rows[:, off[i]:off[i + 1]].copy(), SLOPES, half, in_place=True)
                 for i in range(len(self._lengths))]
        return parts[0] if len(parts) == 1 else np.ascontiguousarray(np.concatenate(parts, axis=1))

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> dict[str, Any]:
        assert self.map is not None, "agent 'global': call reset(map) first"
        from aligner.global_align import D_MAX, TOLERANCE
        from aligner.global_dp import search
        from aligner.sequence_costs import SCALE, node_costs

        test = self._centred(self.describe(obs))
        # the new frame's z row against each reference, once, on arrival
        row = np.concatenate([node_costs(test, r)[0] for r in self._refs])
        self._rows[:-1] = self._rows[1:]
        self._rows[-1] = row
        self._count = min(self._count + 1, len(self._rows))
        cost = self.window_costs()
        # two candidates: the second is the best state outside the first's +-TOLERANCE (far_marginal)
        gp = search(cost, self._lengths, d_max=D_MAX, hidden=self._hidden, jump=self._jump, window=TOLERANCE,
                    candidates=2)
        state = int(gp.state[-1])
        matched = state >= 0
        if matched:
            score = (gp.value - min(int(gp.far_marginal[-1]), int(gp.hidden_marginal[-1]))) / SCALE
        else:
            score = (int(gp.best_marginal[-1]) - gp.value) / SCALE
        pick = state if matched else int(gp.best_state[-1])
        ref, frame = (int(v) for v in self.map.locate(pick))
        confidence = 1.0 / (1.0 + math.exp(min(max(score, -50.0), 50.0)))
        max_score = self.config["max_score"]
        abstain = not matched or (max_score is not None and score > max_score)
        self.last = {"mode": "matched" if matched else "hidden", "score": score, "state": state, "pick": pick,
                     "window": self._count}
        return match_action(ref, frame, confidence, abstain=abstain)
