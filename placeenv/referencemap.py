"""The map an agent localises against: :class:`ReferenceMap` (re-exported by :mod:`placeenv.env`)."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from scenes.dataset import Run


class ReferenceMap:
    """The map: the N reference runs (earlier experiences) an agent localises against.

    Available from reset as ``env.unwrapped.map`` and ``info["map"]``; the same object for
    the life of the environment unless ``configure()`` changes a data key (treat it as
    read-only: its arrays are).

    Attributes:
        names: reference run names, in action order (``action["reference"]`` indexes them).
        lengths: frames per reference.
        s: per reference, ``(m_i,)`` arc length along the route (m) of every frame.
        xy: per reference, ``(m_i, 2)`` positions (m).
        conditions: per reference, its ``run.json`` (condition, speed profile, camera).
        descriptors: per reference, ``(m_i, D)`` float32 L2-normalised descriptors
            (cosine similarity = dot product), computed with :attr:`descriptor`.
        descriptor, descriptor_conf: the extractor's name and full configuration.
    """

    def __init__(self, runs: Sequence[Run], descriptors: Sequence[np.ndarray], descriptor: str, descriptor_conf: dict[str, Any]) -> None:
        self._runs = tuple(runs)
        self.names: tuple[str, ...] = tuple(r.name for r in runs)
        self.lengths: tuple[int, ...] = tuple(len(r) for r in runs)
        self.s: tuple[np.ndarray, ...] = tuple(_readonly(r.s.copy()) for r in runs)
        self.xy: tuple[np.ndarray, ...] = tuple(_readonly(r.xy.copy()) for r in runs)
        self.conditions: tuple[dict[str, Any], ...] = tuple(dict(r.meta) for r in runs)
        self.descriptors: tuple[np.ndarray, ...] = tuple(_readonly(d) for d in descriptors)
        self.descriptor = descriptor
        self.descriptor_conf = dict(descriptor_conf)
        self._init_caches()

    def _init_caches(self) -> None:
        self._frames: dict[tuple[int, bool], np.ndarray] = {}
        self._frame_lru: dict[tuple[int, int], np.ndarray] = {}
        self._stacked: tuple[np.ndarray, np.ndarray] | None = None
        self._extractor = None

    # -- sizes
    def __len__(self) -> int:
        return len(self.names)

    @property
    def num_references(self) -> int:
        return len(self.names)

    @property
    def max_length(self) -> int:
        return max(self.lengths)

    @property
    def descriptor_dim(self) -> int:
        return int(self.descriptors[0].shape[1])

    # -- all frames as one table (for single-frame search)
    @property
    def offsets(self) -> np.ndarray:
        """``(N + 1,)`` start of each reference in :meth:`stacked_descriptors` (read-only)."""
        # made once per ``lengths``: the proposer and the agents read it several times a step,
        # and rebuilding it was ~0.1 ms each time (a tenth of PlaceMatchWindowed-v0's step)
        cached = getattr(self, "_offsets", None)
        if cached is None or cached[0] is not self.lengths:
            cached = (self.lengths, _readonly(np.concatenate([[0], np.cumsum(self.lengths)]).astype(np.int64)))
            self._offsets = cached
        return cached[1]

    def stacked_descriptors(self) -> np.ndarray:
        """``(sum m_i, D)`` descriptors of all references, concatenated in order."""
        if self._stacked is None:
            self._stacked = (_readonly(np.concatenate(self.descriptors)), self.offsets)
        return self._stacked[0]

    def locate(self, flat: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
        """Row(s) of :meth:`stacked_descriptors` -> (reference, frame)."""
        flat = np.asarray(flat)
        ref = np.searchsorted(self.offsets, flat, side="right") - 1
        return ref, flat - self.offsets[ref]

    # -- images (read from disk on demand: the map itself stays small)
    def frames(self, reference: int, gray: bool = False) -> np.ndarray:
        """All frames of one reference: ``(m_i, H, W, 3)`` RGB uint8, or ``(m_i, H, W)`` gray."""
        key = (int(reference), bool(gray))
        if key not in self._frames:
            self._frames[key] = _readonly(self._runs[key[0]].images(gray=gray))
        return self._frames[key]

    def frame(self, reference: int, frame: int) -> np.ndarray:
        """One RGB frame, read from disk (a few recent ones are kept)."""
        key = (int(reference), int(frame))
        if (key[0], False) in self._frames:
            return self._frames[(key[0], False)][key[1]]
        if key not in self._frame_lru:
            import cv2

            im = cv2.imread(str(self._runs[key[0]].frame_paths()[key[1]]), cv2.IMREAD_COLOR)
            if im is None:
                raise OSError(f"frame {key[1]} of reference {self.names[key[0]]} cannot be read")
            if len(self._frame_lru) >= 32:
                self._frame_lru.pop(next(iter(self._frame_lru)))
            self._frame_lru[key] = _readonly(np.ascontiguousarray(im[..., ::-1]))
        return self._frame_lru[key]

    def describe(self, images: np.ndarray) -> np.ndarray:
        """Descriptors of new frames, comparable with :attr:`descriptors`.

        ``images``: one frame or a stack, RGB ``(..., H, W, 3)`` or gray ``(..., H, W)`` uint8.
        Returns ``(n, D)`` float32, L2-normalised.
        """
        from .scenario import normalise_rows, to_gray

        if self._extractor is None:
            from aligner.descriptors import get_extractor

            if self.descriptor == "features":
                raise ValueError("the map's descriptors were given (descriptor='features'): new frames cannot be "
                                 "described; use obs_type='descriptor'")

            self._extractor = get_extractor(self.descriptor, self.descriptor_conf)
        return normalise_rows(self._extractor(to_gray(images)))

    def release(self) -> None:
        """Drop the images read so far."""
        self._init_caches()

    # -- pickling: a memory-mapped descriptor cache travels as its file name, not its bytes,
    # so handing the map to async vector-env callers is cheap.
    def __getstate__(self) -> dict[str, Any]:
        state = {k: v for k, v in self.__dict__.items() if not k.startswith("_") or k == "_runs"}
        state["descriptors"] = tuple(
            ("mmap", d.filename) if isinstance(d, np.memmap) and d.filename else ("array", np.asarray(d))
            for d in self.descriptors
        )
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        descs = []
        for kind, value in state.pop("descriptors"):
            descs.append(np.load(value, mmap_mode="r", allow_pickle=False) if kind == "mmap" else _readonly(value))
        self.__dict__.update(state)
        self.descriptors = tuple(descs)
        self._init_caches()

    def __repr__(self) -> str:
        runs = ", ".join(f"{n}:{m}" for n, m in zip(self.names, self.lengths))
        return f"ReferenceMap({runs}; {self.descriptor} D={self.descriptor_dim})"


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a) if not isinstance(a, np.memmap) else a
    if a.flags.writeable:
        a.setflags(write=False)
    return a



__all__ = ["ReferenceMap"]
