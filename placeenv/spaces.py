"""The action space of PlaceMatch-v0 and the checking of actions.

``MatchSpace`` (and its vector-env batch), the helpers that build actions
(:func:`match_action`, :func:`abstain_action`) and :func:`parse_action`, the one check
that both ``PlaceMatchEnv.step()`` and ``MatchSpace.contains()`` use so that they agree.
Re-exported by :mod:`placeenv.env`.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.error import InvalidAction
from gymnasium.vector.utils import batch_space, iterate

ACTION_KEYS = frozenset({"reference", "frame", "abstain", "confidence"})


class InvalidActionError(InvalidAction, ValueError):
    """An action outside the action space: wrong type, key, shape or range; the message says which."""


class MatchSpace(spaces.Dict):
    """The action space: ``{"abstain", "reference", "frame", "confidence"}``.

    A :class:`gymnasium.spaces.Dict` that knows each reference's length: ``sample()``
    draws a frame inside the drawn reference and ``contains()`` rejects frames past the
    end of a shorter reference.
    """

    def __init__(self, lengths: Sequence[int], seed: int | None = None) -> None:
        self.lengths = np.asarray(lengths, dtype=np.int64)
        if self.lengths.ndim != 1 or len(self.lengths) == 0 or (self.lengths <= 0).any():
            raise ValueError(f"MatchSpace needs positive reference lengths, got {lengths!r}")
        super().__init__(
            {
                "abstain": spaces.Discrete(2),
                "reference": spaces.Discrete(len(self.lengths)),
                "frame": spaces.Discrete(int(self.lengths.max())),
                "confidence": spaces.Box(0.0, 1.0, shape=(), dtype=np.float32),
            },
            seed=seed,
        )

    def sample(self, mask: dict[str, Any] | None = None, probability: dict[str, Any] | None = None) -> dict[str, Any]:
        out = super().sample(mask=mask, probability=probability)
        if mask is None and probability is None:
            # uniform over the frames of the drawn reference, never past its end
            out["frame"] = np.int64(self.spaces["frame"].np_random.integers(self.lengths[out["reference"]]))
        return out

    def contains(self, x: Any) -> bool:
        """True exactly when :meth:`PlaceMatchEnv.step` accepts ``x`` (optional keys may be left out)."""
        try:
            parse_action(x, self.lengths)
        except InvalidActionError:
            return False
        return True

    def __eq__(self, other: Any) -> bool:
        return isinstance(other, MatchSpace) and np.array_equal(self.lengths, other.lengths)

    def __repr__(self) -> str:
        return f"MatchSpace(lengths={self.lengths.tolist()})"


class BatchedMatchSpace(spaces.Dict):
    """``MatchSpace`` batched for vector envs: each key batched, frames sampled in range."""

    def __init__(self, space: MatchSpace, n: int) -> None:
        self.lengths = space.lengths
        self.n = int(n)
        super().__init__({k: batch_space(v, n) for k, v in space.spaces.items()})

    def sample(self, mask: dict[str, Any] | None = None, probability: dict[str, Any] | None = None) -> dict[str, Any]:
        out = super().sample(mask=mask, probability=probability)
        if mask is None and probability is None:
            rng = self.spaces["frame"].np_random
            out["frame"] = np.floor(rng.random(self.n) * self.lengths[out["reference"]]).astype(out["frame"].dtype)
        return out

    def contains(self, x: Any) -> bool:
        """True when every sub-env's action is one that ``step()`` accepts (optional keys may be left out)."""
        try:
            for action in _iterate_batched(self, x):
                parse_action(action, self.lengths)
        except InvalidActionError:
            return False
        return True


@batch_space.register(MatchSpace)
def _batch_match_space(space: MatchSpace, n: int = 1) -> BatchedMatchSpace:
    return BatchedMatchSpace(space, n)


@iterate.register(BatchedMatchSpace)
def _iterate_batched(space: BatchedMatchSpace, items: Any) -> list[dict[str, Any]]:
    """Split a batched action into the sub-envs' actions, keeping only the keys given.

    Gymnasium's Dict version reads every key of the space, so a batch without the
    optional ``abstain`` / ``confidence`` failed with ``KeyError`` in vector envs.
    """
    if not isinstance(items, Mapping):
        raise InvalidActionError(f"a batched action must be a dict of arrays, got {type(items).__name__}")
    unknown = set(items) - ACTION_KEYS
    if unknown:
        raise InvalidActionError(f"action has unknown key(s) {sorted(unknown)}; known: {sorted(ACTION_KEYS)}")
    keys = [k for k in space.spaces if items.get(k) is not None]
    if not keys:
        raise InvalidActionError(f"a batched action needs at least one of {sorted(ACTION_KEYS)}, got {items!r}")
    columns = []
    for k in keys:
        v = np.asarray(items[k])
        if v.ndim == 0 or v.shape[0] != space.n:
            raise InvalidActionError(f"batched action {k!r} must have {space.n} rows (one per sub-env), got shape {v.shape}")
        columns.append(v)
    return [{k: col[i] for k, col in zip(keys, columns)} for i in range(space.n)]


def match_action(reference: int, frame: int, confidence: float | None = None, *, abstain: bool = False) -> dict[str, Any]:
    """An action answering "reference ``reference``, frame ``frame``" (optionally abstaining
    but still naming the best guess, which the PR curve uses)."""
    action: dict[str, Any] = {"abstain": int(bool(abstain)), "reference": int(reference), "frame": int(frame)}
    if confidence is not None:
        action["confidence"] = np.array(min(1.0, max(0.0, float(confidence))), dtype=np.float32)
    return action


def abstain_action() -> dict[str, Any]:
    """An action that abstains without a guess."""
    return {"abstain": 1}


def parse_action(action: Any, lengths: Sequence[int], names: Sequence[str] | None = None) -> tuple[int, int, int, float]:
    """Check an action against references of ``lengths`` frames: ``(abstain, reference,
    frame, confidence)``, -1 / NaN for what is left out; :class:`InvalidActionError` with
    the reason otherwise. ``step()`` and ``MatchSpace.contains()`` both use it, so they agree."""
    if not isinstance(action, Mapping):
        raise InvalidActionError(
            f"action must be a dict with keys 'reference', 'frame' (and optional 'abstain', 'confidence'), "
            f"got {type(action).__name__}: {action!r}"
        )
    unknown = set(action) - ACTION_KEYS
    if unknown:
        raise InvalidActionError(f"action has unknown key(s) {sorted(unknown)}; known: {sorted(ACTION_KEYS)}")
    abstain = _scalar_int(action.get("abstain", 0), "abstain", 2)
    has_ref, has_frame = action.get("reference") is not None, action.get("frame") is not None
    if has_ref != has_frame or (not abstain and not has_ref):
        raise InvalidActionError(f"a match needs both 'reference' and 'frame' (only abstaining may omit them); got {action!r}")
    ref = frame = -1
    if has_ref:
        ref = _scalar_int(action["reference"], "reference", len(lengths))
        frame = _scalar_int(action["frame"], "frame", int(max(lengths)))
        if frame >= lengths[ref]:
            name = f"{names[ref]!r} " if names is not None else ""
            raise InvalidActionError(
                f"action frame {frame} is past the end of reference {ref} ({name}has "
                f"{lengths[ref]} frames, 0..{lengths[ref] - 1})"
            )
    confidence = math.nan
    if action.get("confidence") is not None:
        c = np.asarray(action["confidence"])
        if c.shape != () or c.dtype.kind not in "fiu":
            raise InvalidActionError(f"action confidence must be a scalar number, got shape {c.shape} dtype {c.dtype}")
        confidence = float(c)
        if not 0.0 <= confidence <= 1.0:
            raise InvalidActionError(f"action confidence {confidence} is outside [0, 1]")
    return abstain, ref, frame, confidence


def _scalar_int(value: Any, key: str, n: int) -> int:
    v = np.asarray(value)
    if v.shape != ():
        raise InvalidActionError(f"action {key} must be a scalar, got shape {v.shape}: {value!r}")
    if v.dtype.kind == "b" and key == "abstain":
        return int(v)
    if v.dtype.kind not in "iu":
        raise InvalidActionError(f"action {key} must be an integer, got {v.dtype}: {value!r}")
    i = int(v)
    if not 0 <= i < n:
        raise InvalidActionError(f"action {key} {i} is out of range 0..{n - 1}")
    return i


__all__ = ["ACTION_KEYS", "InvalidActionError", "MatchSpace", "BatchedMatchSpace", "match_action", "abstain_action",
           "parse_action"]
