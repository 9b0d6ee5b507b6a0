"""SeqSLAM run online: the aligner's SeqSLAM steps over the last ds + 1 frames."""
from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from ..env import ReferenceMap, match_action
from ..scenario import to_gray
from .base import Agent


class SeqSLAMAgent(Agent):
    """SeqSLAM (Milford & Wyeth 2012, OpenSeqSLAM defaults) answering the newest frame.

    Uses :mod:`aligner.baselines.seqslam`'s building blocks on a sliding window: per
    reference the difference matrix of the last ``ds + 1`` test thumbnails (64x32, patch
    normalised) against every reference frame, local contrast enhancement, then the
    look-back sequence search (``sequence="lookback"``: trajectories over frames
    ``j - ds .. j``, all an online agent has seen) at velocities ``v_min .. v_max``. The
    answer is the reference frame of lowest ratio (best / second best outside
    ``rwindow``), lowest over references; confidence ``1 - ratio``; with ``max_ratio``
    set it abstains (naming its guess) above it. Needs ``obs_type="image"``.
    """

    name = "seqslam"
    requires_obs = "image"

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        return {"ds": 10, "v_min": 0.8, "v_max": 1.2, "v_step": 0.1, "contrast_window": 10, "rwindow": 10,
                "descriptor_conf": None, "max_ratio": None}

    def __init__(self, config: dict[str, Any] | None = None) -> None:
        super().__init__(config)
        from aligner.baselines import seqslam

        self._seqslam = seqslam
        if int(self.config["ds"]) < 1:
            raise ValueError(f"agent 'seqslam': ds must be >= 1, got {self.config['ds']}")
        self._vs = seqslam.velocities(self.config)
        self._t = seqslam.sequence_offsets(int(self.config["ds"]), "lookback")
        self._refs_of: ReferenceMap | None = None
        self._refs: list[np.ndarray] = []

    def reset(self, map_info: ReferenceMap, info: dict[str, Any] | None = None) -> None:
        super().reset(map_info, info)
        from aligner.descriptors import get_extractor

        self._extractor = get_extractor("seqslam", self.config["descriptor_conf"])
        if self._refs_of is not map_info:  # reference thumbnails once per map, not per episode
            self._refs = [self._extractor(to_gray(map_info.frames(i))).astype(np.float64) for i in range(len(map_info))]
            self._refs_of = map_info
        self._columns = [deque(maxlen=len(self._t)) for _ in self._refs]

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> dict[str, Any]:
        obs = np.asarray(obs)
        if obs.ndim != 3:
            raise ValueError(f"agent 'seqslam' needs RGB frames (obs_type='image'), got an observation of shape {obs.shape}")
        x = self._extractor(to_gray(obs)).astype(np.float64)
        ss = self._seqslam
        best = (np.inf, 0, 0)
        for i, y in enumerate(self._refs):
            self._columns[i].append(ss.difference_matrix(x, y)[:, 0])
            d = np.stack(self._columns[i], axis=1)  # (m_i, frames seen, at most ds + 1)
            dd = ss.enhance_contrast(d, int(self.config["contrast_window"]))
            s = ss.sequence_scores(dd, self._t, self._vs)
            ratio = ss.ratio_scores(s, None, int(self.config["rwindow"]))[:, -1]
            f = int(np.argmin(ratio))
            if ratio[f] < best[0]:
                best = (float(ratio[f]), i, f)
        ratio, ref, frame = best
        if not np.isfinite(ratio):
            ratio = 1.0
        max_ratio = self.config["max_ratio"]
        return match_action(ref, frame, 1.0 - ratio, abstain=max_ratio is not None and ratio > max_ratio)
