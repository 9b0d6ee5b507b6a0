"""Features: one descriptor row per frame of a run, cached as ``.npy``.

Keyed by the run's content and the feature's full specification. A feature is a
registered extractor plus an optional *transform* that makes it usable with the paper's
cosine cost (eq. 1): ``"bits"`` unpacks a binary descriptor to +-1 (then
``cos = 1 - 2 Hamming / D``, a monotone function of the Hamming distance), ``"centre"``
removes SeqSLAM's 127 offset (its thumbnails are ``127 + z``, whose cosines are all ~1).
"""
from __future__ import annotations

import copy
import hashlib
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from aligner.atomic import atomic_path
from scenes.dataset import POSES_FILE, Run

from .errors import ExperimentError, _digest

#: bump when the layout of the feature cache changes
FEATURE_CACHE_VERSION = 1
#: transforms a feature may apply to its extractor's output (see the module docstring)
TRANSFORMS = (None, "bits", "centre")


def feature_spec(feature: str | Mapping[str, Any]) -> dict[str, Any]:
    """``"hog"`` or ``{"extractor": ..., "conf": ..., "transform": ...}`` as a full spec.

    A string names a registered extractor; ``"<extractor>+bits"`` / ``"<extractor>+centre"``
    add a transform. The spec's ``name`` is its label in tables.
    """
    from aligner.descriptors import available, get_extractor, known

    if isinstance(feature, str):
        name, _, transform = feature.partition("+")
        spec = {"name": feature, "extractor": name, "conf": None, "transform": transform or None}
    elif isinstance(feature, Mapping):
        unknown = set(feature) - {"name", "extractor", "conf", "transform"}
        if unknown or "extractor" not in feature:
            raise ExperimentError(f"feature {dict(feature)!r}: needs 'extractor'; unknown key(s) {sorted(unknown)}")
        spec = {"conf": None, "transform": None, **copy.deepcopy(dict(feature))}
        spec.setdefault("name", spec["extractor"] + (f"+{spec['transform']}" if spec["transform"] else ""))
    else:
        raise ExperimentError(f"feature must be a name or a dict, got {feature!r}")
    if not known(spec["extractor"]):
        raise ExperimentError(f"feature {spec['name']!r}: unknown extractor {spec['extractor']!r}; available: {available()}")
    if spec["transform"] not in TRANSFORMS:
        raise ExperimentError(f"feature {spec['name']!r}: unknown transform {spec['transform']!r}; choose from {TRANSFORMS}")
    try:
        ext = get_extractor(spec["extractor"], spec["conf"])
    except ValueError as e:
        raise ExperimentError(f"feature {spec['name']!r}: {e}") from None
    if spec["transform"] == "bits" and not ext.binary:
        raise ExperimentError(f"feature {spec['name']!r}: 'bits' needs a binary extractor, {spec['extractor']!r} is not")
    spec["conf"] = dict(ext.conf)
    return spec


def is_float_feature(spec: Mapping[str, Any]) -> bool:
    """The feature gives float rows the cosine cost can take (binary ones need ``+bits``)."""
    from aligner.descriptors import get_extractor

    return spec["transform"] == "bits" or not get_extractor(spec["extractor"], spec["conf"]).binary


def _transform(x: np.ndarray, transform: str | None) -> np.ndarray:
    if transform is None:
        return x
    if transform == "bits":
        return (np.unpackbits(np.asarray(x, dtype=np.uint8), axis=1).astype(np.float32) * 2.0 - 1.0)
    if transform == "centre":
        return np.asarray(x, dtype=np.float32) - 127.0
    raise ExperimentError(f"unknown transform {transform!r}")


def _save_npy_atomic(path: Path, array: np.ndarray) -> None:
    with atomic_path(path, ".tmp") as tmp, open(tmp, "wb") as f:
        np.save(f, array)


def feature_cache_key(run: Run, spec: Mapping[str, Any]) -> dict[str, Any]:
    """Everything a run's cached features depend on."""
    return {
        "version": FEATURE_CACHE_VERSION,
        "run_path": str(run.path.resolve()),
        "run": run.meta,
        "poses_sha256": hashlib.sha256((run.path / POSES_FILE).read_bytes()).hexdigest(),
        "feature": dict(spec),
    }


def run_features(run: Run, feature: str | Mapping[str, Any] = "hog", *, cache: bool = True,
                 progress: bool = False, chunk: int = 64) -> np.ndarray:
    """``(n, D)`` features of a run's frames (raw extractor output, then the transform), cached.

    Rows are *not* normalised: SeqSLAM's SAD and ABLE-M's Hamming need the raw values, and
    the cosine cost normalises by itself.
    """
    from aligner.descriptors import get_extractor
    from placeenv.scenario import cache_root
    from tqdm import tqdm

    spec = feature_spec(feature)
    key = feature_cache_key(run, spec)
    path = cache_root() / "experiments" / "features" / f"{run.name}-{spec['extractor']}-{_digest(key, 16)}.npy"
    if cache and path.is_file():
        try:
            arr = np.load(path, allow_pickle=False)
            if len(arr) == len(run):
                return arr
        except (OSError, ValueError):
            pass  # a damaged entry is recomputed
    ext = get_extractor(spec["extractor"], spec["conf"])
    colour = bool(getattr(ext, "needs_colour", False))
    paths = run.frame_paths()
    out = []
    import cv2

    with tqdm(total=len(paths), desc=f"{spec['name']} {run.name}", unit="frame", disable=not progress, leave=False) as bar:
        for a in range(0, len(paths), chunk):
            ims = []
            for p in paths[a : a + chunk]:
                im = cv2.imread(str(p), cv2.IMREAD_COLOR)
                if im is None:
                    raise ExperimentError(f"frame {p} cannot be read")
                # one grey conversion for every feature (placeenv.scenario.to_gray's weights)
                ims.append(im[..., ::-1] if colour else cv2.cvtColor(im, cv2.COLOR_BGR2GRAY))
            out.append(ext(np.stack(ims)))
            bar.update(len(ims))
    arr = _transform(np.concatenate(out), spec["transform"])
    if cache:
        _save_npy_atomic(path, arr)
    return arr
