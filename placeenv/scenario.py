"""Where an environment's data comes from: a dataset folder, or a named scenario cached on disk.

A *scenario* is a :mod:`scenes` preset rendered with a seed at a frame size. It is
generated on first use into the cache (``$PLACEMATCH_CACHE``, else
``$XDG_CACHE_HOME/placematch``, else ``~/.cache/placematch``) under ``scenarios/<preset>-seed<seed>-<W>x<H>-<hash>/``, where
the hash covers the preset's full configuration (so an edited preset is a new entry).
Generation happens in ``<entry>.partial/`` (resumable: :mod:`scenes` writes runs
atomically) and the folder is renamed into place when complete, under a file lock, so
concurrent makers (e.g. the workers of an async vector env) render it once.

Descriptors are cached the same way under ``descriptors/``: one ``.npy`` per run, keyed
by the run's content and the extractor's name and configuration, rows L2-normalised
(cosine similarity is then a dot product).
"""
from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shutil
import warnings
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from placematch_io import cache_root
from scenes.dataset import DATASET_FILE, POSES_FILE, Dataset, DatasetError, Run, load_dataset

#: the scenario ``gym.make("PlaceMatch-v0")`` uses when given neither dataset nor scenario
DEFAULT_SCENARIO = "demo"
#: bump when the on-disk layout of the descriptor cache changes
DESCRIPTOR_CACHE_VERSION = 2


class ScenarioError(ValueError):
    """A scenario or dataset argument that cannot be resolved; the message names it."""


def _digest(data: Any, n: int = 12) -> str:
    blob = json.dumps(data, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:n]


def _normalise_size(size: Any) -> tuple[int, int] | None:
    if size is None:
        return None
    if isinstance(size, str):
        from aligner.sequences import parse_size

        try:
            return parse_size(size)
        except ValueError as e:
            raise ScenarioError(str(e)) from None
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError):
        raise ScenarioError(f"size {size!r} must be (width, height) or 'WxH'") from None
    if w <= 0 or h <= 0:
        raise ScenarioError(f"size {size!r} must be positive")
    return w, h


def scenario_config(preset: str, seed: int = 0, size: Any = None,
                    overrides: dict[str, Any] | None = None) -> Any:
    """The plan of a preset with its seed, frame size and optional further overrides.

    The one resolution of a scenario's configuration (:func:`scenes.plan.resolve`): a
    frozen :class:`scenes.plan.DatasetPlan`, itself the full checked generator
    configuration as a read-only dict, handed on to the generator as it is.

    Raises:
        ScenarioError: unknown preset (the message lists the known ones), bad seed or size;
            a bad override raises the ValueError of the part at fault, naming it.
    """
    from scenes import presets
    from scenes.plan import resolve

    if not isinstance(preset, str) or preset not in presets.PRESETS:
        raise ScenarioError(f"unknown scenario {preset!r}; presets: {sorted(presets.PRESETS)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ScenarioError(f"scenario_seed must be an integer, got {seed!r}")
    wh = _normalise_size(size)
    # seed and size last: they are the scenario's, whatever the overrides say
    over: dict[str, Any] = {**(overrides or {}), "seed": int(seed),
                            "size": list(wh) if wh is not None else presets.PRESETS[preset]["size"]}
    return resolve(preset, over)


def _config_size(conf: dict[str, Any]) -> tuple[int, int] | None:
    size = conf.get("size") or conf.get("camera", {}).get("size")
    try:
        return _normalise_size(size)
    except ScenarioError:
        return None


def scenario_dir(preset: str, seed: int = 0, size: Any = None) -> Path:
    """The cache folder a scenario is (or will be) generated into."""
    return scenario_entry_dir(scenario_config(preset, seed, size), preset, seed, size)


def scenario_entry_dir(conf: Any, preset: str, seed: int, size: Any = None) -> Path:
    """The cache folder of a scenario whose plan (or configuration) ``conf`` is; the hash covers all of it."""
    wh = _config_size(conf) or _normalise_size(size)
    tag = f"{wh[0]}x{wh[1]}" if wh else "default"
    return cache_root() / "scenarios" / f"{preset}-seed{int(seed)}-{tag}-{_digest(conf, 8)}"


@contextlib.contextmanager
def _file_lock(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _is_dataset(path: Path) -> bool:
    return (path / DATASET_FILE).is_file()


def _generate(conf: dict[str, Any], out_dir: Path, progress: bool) -> Path:
    # the one place that renders (tests replace it to count renders)
    from scenes.generate import main

    return main(conf, out_dir, progress=progress)


def ensure_scenario(preset: str, seed: int = 0, size: Any = None, *, progress: bool = True,
                    plan: Any = None) -> Path:
    """The dataset folder of a scenario, generating it into the cache on first use.

    A second call (from any process) finds the folder and renders nothing. ``plan`` is
    the scenario's :func:`scenario_config` when the caller resolved it already.
    """
    conf = plan if plan is not None else scenario_config(preset, seed, size)  # resolved once; passed on as it is
    final = scenario_entry_dir(conf, preset, seed, size)
    if _is_dataset(final):
        return final
    with _file_lock(final.with_name(final.name + ".lock")):
        if _is_dataset(final):  # another process finished it while we waited
            return final
        partial = final.with_name(final.name + ".partial")
        out = Path(_generate(conf, partial, progress))
        if not _is_dataset(out):
            raise ScenarioError(f"scenario {preset!r}: the generator wrote no {DATASET_FILE} in {out}")
        if final.exists():
            shutil.rmtree(final)
        os.replace(out, final)
    return final


def resolve_dataset(
    dataset: str | Path | None = None,
    scenario: str | None = None,
    scenario_seed: int = 0,
    size: Any = None,
    *,
    progress: bool = True,
) -> Dataset:
    """Load ``dataset`` (a folder written by :mod:`scenes`, or any layout of
    :mod:`aligner.datasets` via :mod:`placeenv.realdata`), else the cached ``scenario``.

    With neither, the :data:`DEFAULT_SCENARIO`. Raises :class:`ScenarioError` (or
    :class:`scenes.dataset.DatasetError`) naming the bad argument.
    """
    if dataset is not None and scenario is not None:
        raise ScenarioError("give either dataset or scenario, not both")
    if dataset is not None:
        if size is not None:
            raise ScenarioError("size applies to a generated scenario; a dataset's frames are used as stored")
        from .realdata import is_real, open_real

        path = Path(dataset["root"] if isinstance(dataset, dict) and "root" in dataset else dataset).expanduser()
        if not path.is_dir():
            raise ScenarioError(f"dataset folder {path} does not exist")
        if isinstance(dataset, dict) or is_real(path):  # VPR-Bench, run folders + truth: brought in once
            path = open_real(dataset, progress=progress)[0]
        return load_dataset(path)
    return load_dataset(ensure_scenario(scenario or DEFAULT_SCENARIO, scenario_seed, size, progress=progress))


# --------------------------------------------------------------------------- descriptors


def normalise_rows(x: np.ndarray) -> np.ndarray:
    """Rows scaled to unit L2 norm (all-zero rows stay zero), float32."""
    x = np.asarray(x, dtype=np.float32)
    # divided by each row's largest magnitude first: the squares of x1e20 overflow float32
    # (the norm became inf and the row zero); of 1e-30, underflow to 0
    peak = np.abs(x).max(axis=1, keepdims=True) if x.size else np.zeros((len(x), 1), np.float32)
    x = np.divide(x, peak, out=np.zeros_like(x), where=peak > 0)
    n = np.linalg.norm(x, axis=1, keepdims=True)
    out = np.divide(x, n, out=np.zeros_like(x), where=n > 0)
    # rounding may leave a lone component a hair above 1: keep inside the observation Box
    return np.clip(out, -1.0, 1.0, out=out)


def to_gray(images: np.ndarray) -> np.ndarray:
    """RGB ``(..., H, W, 3)`` uint8 -> gray ``(n, H, W)`` with OpenCV's weights.

    Map and observations both go through this one conversion (PNG decoders' own
    grayscale differs by a grey level here and there, enough to move a descriptor).
    """
    import cv2

    images = np.asarray(images)
    if images.ndim == 3 and images.shape[-1] != 3:
        return images  # already a gray stack
    if images.ndim == 2:
        return images[None]
    flat = images.reshape(-1, *images.shape[-3:])
    return np.stack([cv2.cvtColor(np.ascontiguousarray(im), cv2.COLOR_RGB2GRAY) for im in flat])


def descriptor_key(run: Run, descriptor: str, conf: dict[str, Any]) -> dict[str, Any]:
    """Everything a run's cached descriptors depend on (stored beside them)."""
    poses = (run.path / POSES_FILE).read_bytes()
    return {
        "version": DESCRIPTOR_CACHE_VERSION,
        "run_path": str(run.path.resolve()),
        "run": run.meta,
        "poses_sha256": hashlib.sha256(poses).hexdigest(),
        "descriptor": descriptor,
        "conf": conf,
    }


def _save_npy_atomic(path: Path, array: np.ndarray) -> None:
    from aligner.atomic import atomic_path  # lazily, like the other aligner imports here

    with atomic_path(path, ".tmp") as tmp, open(tmp, "wb") as f:
        np.save(f, array)


def _describe_run(run: Run, extractor: Any, progress: bool, chunk: int = 64) -> np.ndarray:
    from tqdm import tqdm

    paths = run.frame_paths()
    out = []
    with tqdm(total=len(paths), desc=f"describing {run.name} ({extractor.name})", unit="frame",
              disable=not progress, leave=False) as bar:
        for a in range(0, len(paths), chunk):
            out.append(extractor(to_gray(_read_rgb(paths[a : a + chunk]))))
            bar.update(min(chunk, len(paths) - a))
    return normalise_rows(np.concatenate(out))


def _read_rgb(paths: list[Path]) -> np.ndarray:
    import cv2

    ims = []
    for p in paths:
        im = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if im is None:
            raise DatasetError(f"frame {p} cannot be read")
        ims.append(im[..., ::-1])
    return np.stack(ims)


def run_descriptors(
    run: Run, descriptor: str = "hog", conf: dict[str, Any] | None = None, *, cache: bool = True, progress: bool = False
) -> np.ndarray:
    """L2-normalised ``(n, D)`` float32 descriptors of a run's frames, cached on disk.

    A cached array is memory-mapped read-only, so many environments (and the workers of
    an async vector env) share one copy. If the cache is not writable the descriptors
    are computed in memory, with a warning.
    """
    from aligner.descriptors import get_extractor

    from .realdata import FEATURES, run_features

    if descriptor == FEATURES:  # given with the dataset, not computed
        return run_features(run.path)
    extractor = get_extractor(descriptor, conf)
    if extractor.binary:
        raise ScenarioError(
            f"descriptor {descriptor!r} is binary (bit-packed); the environment needs a float descriptor"
        )
    key = descriptor_key(run, descriptor, extractor.conf)
    path = cache_root() / "descriptors" / f"{run.name}-{descriptor}-{_digest(key, 16)}.npy"
    if cache and path.is_file():
        try:
            arr = np.load(path, mmap_mode="r", allow_pickle=False)
            if arr.ndim == 2 and len(arr) == len(run):
                return arr
        except (OSError, ValueError):
            pass  # a damaged entry is recomputed below
    desc = _describe_run(run, extractor, progress)
    if not cache:
        return desc
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        _save_npy_atomic(path, desc)
        meta = path.with_suffix(".json")
        from scenes.dataset import write_json_atomic

        write_json_atomic(meta, key)
        return np.load(path, mmap_mode="r", allow_pickle=False)
    except OSError as e:
        warnings.warn(f"descriptor cache {path.parent} not writable ({e}); computing in memory", stacklevel=2)
        desc.setflags(write=False)
        return desc


__all__ = [
    "DEFAULT_SCENARIO",
    "ScenarioError",
    "DatasetError",
    "cache_root",
    "scenario_config",
    "scenario_entry_dir",
    "scenario_dir",
    "ensure_scenario",
    "resolve_dataset",
    "normalise_rows",
    "run_descriptors",
]
