"""Scoring a PlaceMatch-v0 run: :class:`LocalisationScore` and the figures it reports.

Precision, recall, errors and the PR curve per episode (:func:`summarise`,
:func:`pr_summary`) and the per-step log (:data:`LOG_FIELDS`, :func:`write_log_csv`,
:func:`append_log_csv`).
Re-exported by :mod:`placeenv.wrappers`.
"""
from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import Any, Sequence

import gymnasium as gym
import numpy as np

#: columns of the per-step log (one row per answered test frame)
LOG_FIELDS = (
    "episode", "step", "test_run", "test_frame", "s", "reference", "frame", "abstain",
    "confidence", "error_m", "correct", "has_match", "outcome", "reward",
)
#: keys of ``info["decision"]`` that the env leaves out when it has no value for them
_OPTIONAL_DECISION_KEYS = ("confidence", "error_m")
#: the "share within X m" figures of a summary
WITHIN_M = (5.0, 10.0, 15.0)


def summarise(rows: Sequence[dict[str, Any]], ref_s: Sequence[np.ndarray], tolerance_m: float,
              error_unit: str = "m", tolerance: float | None = None) -> dict[str, Any]:
    """Localisation figures of a list of per-step decisions (rows of :data:`LOG_FIELDS`).

    Precision = TP / committed answers; recall = TP / frames that have a true match (the
    field's convention: a wrong answer where a match exists is a miss too). Errors are
    over committed answers. When every answered frame carries a confidence, the PR curve
    sweeps it (accept when confidence >= threshold) over the agent's best guesses,
    abstentions included, with :mod:`aligner.metrics`; its thresholds are confidences.
    ``error_unit`` is the errors' unit ("m", or "frames" for a frame-list truth: the
    ``*_m`` keys keep their names for old readers) and ``tolerance`` the tolerance that
    decided correctness, in it (default ``tolerance_m``); both are part of the summary.
    """
    n = len(rows)
    outcome = np.array([r["outcome"] for r in rows], dtype=object)
    committed = np.array([not r["abstain"] for r in rows], dtype=bool)
    has_match = np.array([r["has_match"] for r in rows], dtype=bool)
    err = np.array([r["error_m"] for r in rows], dtype=np.float64)
    counts = {k: int((outcome == k).sum()) for k in ("TP", "FP", "FN", "TN")}
    err_c = err[committed & np.isfinite(err)]
    out: dict[str, Any] = {
        "steps": n,
        "answered": int(committed.sum()),
        "abstained": int(n - committed.sum()),
        **{k.lower(): v for k, v in counts.items()},
        "precision": counts["TP"] / (counts["TP"] + counts["FP"]) if counts["TP"] + counts["FP"] else math.nan,
        "recall": counts["TP"] / int(has_match.sum()) if has_match.any() else math.nan,
        "mean_error_m": float(err_c.mean()) if len(err_c) else math.nan,
        "median_error_m": float(np.median(err_c)) if len(err_c) else math.nan,
        "reward": float(sum(r["reward"] for r in rows)),
        "tolerance_m": float(tolerance_m),
        "error_unit": error_unit,
        "tolerance": float(tolerance_m if tolerance is None else tolerance),
    }
    for x in WITHIN_M:
        out[f"within_{x:g}m"] = float((err_c <= x).mean()) if len(err_c) else math.nan
    out.update(pr_summary(rows, ref_s, tolerance_m))
    return out


def pr_summary(rows: Sequence[dict[str, Any]], ref_s: Sequence[np.ndarray], tolerance_m: float) -> dict[str, Any]:
    """PR curve, AUC, P@100R (VPR_Tutorial's) and R@100P over the agent's confidences (empty if any is missing).

    ``ref_s`` gives the number of references; correctness is the rows' own verdicts.
    """
    conf = np.array([r["confidence"] for r in rows], dtype=np.float64)
    if len(rows) == 0 or not np.isfinite(conf).all():
        return {}
    from aligner.matches import Matches
    from aligner.metrics import GroundTruth, GroundTruthError, auc, pr_curve, precision_at_full_recall, recall_at_full_precision

    ref = np.array([r["reference"] for r in rows], dtype=np.int64)
    frame = np.array([r["frame"] for r in rows], dtype=np.int64)
    m, n_ref = len(rows), len(ref_s)
    local_frame = np.full((n_ref, m), -1, dtype=np.int64)
    local_cost = np.full((n_ref, m), np.inf)
    guessed = ref >= 0
    local_frame[ref[guessed], np.flatnonzero(guessed)] = frame[guessed]
    local_cost[ref[guessed], np.flatnonzero(guessed)] = 1.0 - conf[guessed]
    matches = Matches("agent", ref, frame, np.where(guessed, 1.0 - conf, np.inf), local_frame, local_cost)
    # the truth is the env's own verdicts (``correct``, ``has_match``), re-encoded as frame
    # truth with tolerance 0: the same as arc-length truth on a generated dataset, and
    # right on real runs too, whose truth (VPR-Bench lists, a correspondence CSV) is not
    # arc length (an arc-length truth found no match there, so no curve at all)
    correct = np.array([bool(r["correct"]) for r in rows], dtype=bool)
    has_match = np.array([bool(r["has_match"]) for r in rows], dtype=bool)
    true_frame = np.full((n_ref, m), -1, dtype=np.int64)
    cols = np.flatnonzero(guessed)
    true_frame[ref[cols], cols] = np.where(correct[cols], frame[cols], frame[cols] + 1)  # +1: a wrong guess misses
    unguessed = np.flatnonzero(has_match & ~guessed)
    true_frame[0, unguessed] = 0  # a true match exists, nothing was guessed: a miss at every threshold
    true_frame[:, ~has_match] = -1  # no true match: never a positive, an accepted guess there is an FP
    try:
        curve = pr_curve(matches, GroundTruth.from_frames(true_frame, 0))
    except GroundTruthError:
        return {}  # no frame had a true match: recall is undefined
    return {
        "auc": auc(curve),
        "precision_at_full_recall": precision_at_full_recall(curve),
        "recall_at_full_precision": recall_at_full_precision(curve),
        "pr_curve": {
            "precision": curve.precision.tolist(),
            "recall": curve.recall.tolist(),
            # lower-is-better scores back to confidences (accept when confidence >= threshold)
            "confidence": (1.0 - curve.thresholds).tolist(),
        },
    }


def log_csv_text(rows: Sequence[dict[str, Any]], header: bool = True) -> str:
    """Per-step rows as CSV text (columns :data:`LOG_FIELDS`), with the header line or without."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=LOG_FIELDS, lineterminator="\n")
    if header:
        w.writeheader()
    for r in rows:
        w.writerow({k: _fmt(r[k]) for k in LOG_FIELDS})
    return buf.getvalue()


def write_log_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """Write per-step rows as CSV into a temporary file beside ``path``, then rename it."""
    from aligner.atomic import write_bytes_atomic  # lazily, like the other aligner imports here

    write_bytes_atomic(path, log_csv_text(rows).encode())


def append_log_csv(path: Path, rows: Sequence[dict[str, Any]]) -> int:
    """Append per-step rows (no header) to the CSV at ``path`` in one write; returns the bytes written.

    One ``write`` of whole lines to a file opened for appending: a kill leaves the lines
    before it, never half of one (the kernel appends a regular file's write whole).
    """
    from placematch_io import no_space

    data = log_csv_text(rows, header=False).encode()
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND)
        try:
            n = os.write(fd, data)
        finally:
            os.close(fd)
    except OSError as e:
        err = no_space(e, path)
        if err is not e:
            raise err from e
        raise
    if n != len(data):  # only a full disk writes short
        raise OSError(f"{path}: appended {n} of {len(data)} bytes of the step log (disk full?)")
    return n


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.6f}"
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    return v


class LocalisationScore(gym.Wrapper):
    """Scores localisation step by step and sums it up at the end of every episode.

    Per step it records the decision the environment reports in ``info["decision"]``
    (reference and frame answered, abstained or not, confidence, error in metres and the
    outcome TP / FP / FN / TN) and the reward. When an episode ends, ``info["localisation"]``
    holds its summary (see :func:`summarise`: precision, recall, mean and median error,
    share within 5 / 10 / 15 m, and the PR curve over the agent's confidences when it
    gave one at every step). :meth:`summary` pools every episode recorded so far.

    Args:
        env: a PlaceMatch-v0 environment (possibly wrapped).
        log_path: if given, the per-step log of all episodes is written there as CSV
            (columns :data:`LOG_FIELDS`): the first episode's end starts a fresh file
            (header and rows into a temporary file, renamed onto ``log_path``), each later
            end appends that episode's rows in one write, ``close()`` the rows of an
            unfinished one. The cost of an episode end is its own rows, not the log's.
    """

    def __init__(self, env: gym.Env, log_path: str | Path | None = None) -> None:
        super().__init__(env)
        self.log_path = Path(log_path) if log_path is not None else None
        self.rows: list[dict[str, Any]] = []  # every step of every episode
        self.episodes: list[dict[str, Any]] = []  # one summary per finished episode
        self._episode = -1
        self._episode_start = 0
        self._step = 0
        self._logged = 0  # rows of self.rows in the log file; 0: this instance has not written it yet

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._episode += 1
        self._episode_start = len(self.rows)
        self._step = 0
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        d = info.get("decision")
        if d is None:
            raise RuntimeError("LocalisationScore needs a PlaceMatch environment (info['decision'] missing)")
        # the env leaves out a confidence or an error it does not have; the log and the
        # figures read NaN for them (a row has every column)
        row = {k: d.get(k, math.nan) for k in LOG_FIELDS if k in d or k in _OPTIONAL_DECISION_KEYS}
        self.rows.append({**row, "episode": self._episode, "step": self._step, "reward": float(reward)})
        self._step += 1
        if terminated or truncated:
            summary = {"episode": self._episode, **self._summarise(self.rows[self._episode_start :])}
            self.episodes.append(summary)
            info["localisation"] = summary
            self._write_log()
        return obs, reward, terminated, truncated, info

    def summary(self) -> dict[str, Any]:
        """Figures over every step recorded so far (all episodes pooled)."""
        return {"episodes": len(self.episodes), **self._summarise(self.rows)}

    def _summarise(self, rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
        base = self.env.unwrapped
        # a frame-list truth judges in frames, with its own tolerance
        return summarise(rows, base.map.s, base.tolerance_m, getattr(base, "error_unit", "m"),
                         getattr(base, "truth_tolerance", None))

    def _write_log(self) -> None:
        """Bring the log file up to ``self.rows`` (a fresh file first, then appends)."""
        if self.log_path is None or self._logged == len(self.rows):
            return
        if self._logged == 0:
            write_log_csv(self.log_path, self.rows)
        else:
            append_log_csv(self.log_path, self.rows[self._logged :])
        self._logged = len(self.rows)

    def close(self) -> None:
        self._write_log()
        super().close()


__all__ = ["LocalisationScore", "summarise", "pr_summary", "write_log_csv", "append_log_csv", "log_csv_text", "LOG_FIELDS",
           "WITHIN_M"]
