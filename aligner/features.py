"""Bring your own descriptors: ``(m, D)`` float matrices from ``.npy`` files, one per run.

Learned descriptors (NetVLAD, CosPlace, MixVPR, AnyLoc, ...) are computed elsewhere and
saved with ``np.save("day_left.npy", desc)``: row ``k`` is frame ``k`` of the run, in the
natural order of its file names (the order ``placematch`` lists frames in). The aligner
and the descriptor-based baselines then use them instead of describing the frames; the
cost is ``1 - cos`` as for every float descriptor.

On the command line ``--features`` is given either once per run, in order (the test's
first, then each reference's), or once as a folder holding ``<run name>.npy`` per run.
Everything is checked before any work: a file that is missing, not a 2-D float array,
holds a non-finite value, has another row count than the run has frames, or a length
that differs between runs, is an error naming the file.

The same stored form serves the **descriptor cache** (:class:`FeatureCache`): the
descriptors ``placematch align`` computes for a folder of frames are kept, as hloc keeps
its features, and a later run with the same frames and the same extractor reads them
instead of decoding and describing every frame again. An entry is keyed by

- the frames' content: the SHA-256 of every frame's name and bytes, hashed from the bytes
  the command reads anyway to check every frame before any work (so a frame rewritten
  with its old size and mtime still misses); each file's digest is remembered with its
  size, mtime, ctime and inode (:class:`FrameDigests`, as git's index), so an unchanged
  folder is not read again;
- the extractor's name and its whole conf, the working size, and the code version: the
  SHA-256 of the source files that make the descriptors (the extractor's module, the
  extractor base, the frame decoding) and the numpy and OpenCV versions.

An entry is one ``.npz`` (the descriptors and the key's JSON), written to a temporary file
and renamed into place, so concurrent writers of one entry each put a whole file there. It
is used only if it reads back whole (the zip's CRC-32), its key JSON equals the one asked
for and its shape fits; otherwise it is recomputed and rewritten, with a warning. Only the
built-in extractors are cached (their code is known); a registered function or a
third-party class is described every time.

The cache is trusted only as far as it is private: a cache folder (or its ``frames``
index folder) owned by another user or writable by group or others is refused, as ssh
refuses such a key folder, with the command that fixes it; an entry file that is not a
regular file owned by the user and unwritable by others, or that holds a non-finite
value, is recomputed with a warning. A new cache folder is made 0700.

Where: ``$PLACEMATCH_FEATURE_CACHE`` (a folder, or ``off``), else
``<cache root>/features`` (:func:`placematch_io.cache_root`: ``$PLACEMATCH_CACHE``, else
``~/.cache/placematch``); ``--no-cache`` turns it off for one command. Remove the folder to
empty it.
"""
from __future__ import annotations

import hashlib
import json
import os
import stat
import time
import warnings
import zipfile
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from placematch_io import atomic_path, cache_root, check_output_folder, write_text_atomic


class FeaturesError(ValueError):
    """A descriptor file that cannot be used; the message names it and says why."""


class FeaturesWarning(UserWarning):
    """A descriptor file that is used after a harmless repair (rows rescaled); named."""


def load_features(path: str | Path, frames: int | None = None, run: str | None = None) -> np.ndarray:
    """One run's ``(m, D)`` descriptors from a ``.npy`` file (memory-mapped), checked.

    Args:
        path: the file.
        frames: the run's frame count the row count must equal (``None``: not checked).
        run: the run's name, for messages.
    """
    path = Path(path)
    who = f"features {path}" + (f" (run {run})" if run else "")
    if not path.is_file():
        raise FeaturesError(f"{who} does not exist")
    try:
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise FeaturesError(f"{who} is not a readable .npy array: {e}") from None
    if not isinstance(arr, np.ndarray) or arr.ndim != 2:
        raise FeaturesError(f"{who} must be a 2-D (frames, D) array, got shape {getattr(arr, 'shape', None)}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise FeaturesError(f"{who} must be float (frames, D) descriptors, got dtype {arr.dtype}")
    if 0 in arr.shape:
        raise FeaturesError(f"{who} is empty (shape {arr.shape})")
    if frames is not None and len(arr) != frames:
        raise FeaturesError(f"{who} has {len(arr)} rows but the run has {frames} frames (one row per frame, in order)")
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        raise FeaturesError(f"{who}: row {int(np.flatnonzero(~finite)[0])} has a non-finite value")
    return scale_extreme_rows(np.asarray(arr, dtype=np.float32), who)


#: rows whose largest magnitude lies outside this range are rescaled: float32 squares of
#: 1e20 overflow (the cosine became inf/inf, every cost 0 and the answer the diagonal), of
#: 1e-20 underflow; within it a D = 10^6 row's squared norm stays finite and nonzero
SAFE_MAGNITUDE = (1e-15, 1e15)


def scale_extreme_rows(desc: np.ndarray, who: str = "features") -> np.ndarray:
    """``desc`` with each row of extreme magnitude divided by its largest absolute value.

    The costs are cosines, which a row's scale does not change, so this changes no cost;
    rows already in :data:`SAFE_MAGNITUDE` are left bit for bit as they are. A warning
    names the file when any row was rescaled.
    """
    peak = np.abs(desc).max(axis=1) if desc.size else np.zeros(len(desc), np.float32)
    lo, hi = SAFE_MAGNITUDE
    extreme = (peak > hi) | ((peak < lo) & (peak > 0))
    if extreme.any():
        desc = np.array(desc, dtype=np.float32, copy=True)
        desc[extreme] /= peak[extreme, None]
        warnings.warn(f"{who}: {int(extreme.sum())} row(s) of magnitude outside {lo:g}..{hi:g} (e.g. row "
                      f"{int(np.flatnonzero(extreme)[0])}: {float(peak[extreme][0]):.3g}) rescaled, which changes "
                      "no cosine cost: float32 would overflow or underflow on them", FeaturesWarning, stacklevel=3)
    return desc


def feature_paths(specs: Sequence[str | Path], runs: Sequence[tuple[str, int]]) -> list[Path]:
    """The ``.npy`` file of every run (``(name, frames)``, the test first) the ``--features``
    values name: one per run in order, or one folder holding ``<run name>.npy``."""
    specs = [Path(s) for s in specs]
    if len(specs) == 1 and specs[0].is_dir():
        return [specs[0] / f"{name}.npy" for name, _ in runs]
    if len(specs) == len(runs):
        return specs
    names = ", ".join(name for name, _ in runs)
    raise FeaturesError(
        f"--features: {len(specs)} file(s) for {len(runs)} runs ({names}); give one .npy per run "
        "(the test's first, then each reference's) or one folder holding <run name>.npy"
    )


def features_header(path: str | Path, frames: int | None = None, run: str | None = None) -> tuple[int, int]:
    """``(rows, D)`` of a ``.npy`` descriptor file from its header alone (no row is read),
    checked as :func:`load_features` checks the shape: for refusing what cannot fit before
    loading anything. A row count other than the run's frames (a stale file) is an error."""
    path = Path(path)
    who = f"features {path}" + (f" (run {run})" if run else "")
    if not path.is_file():
        raise FeaturesError(f"{who} does not exist")
    try:  # memory-mapped: the header is parsed, no row is read
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
        shape, dtype = tuple(arr.shape), arr.dtype
        del arr
    except (OSError, ValueError, EOFError, SyntaxError, AttributeError) as e:
        raise FeaturesError(f"{who} has no readable .npy header: {e}") from None
    if len(shape) != 2:
        raise FeaturesError(f"{who} must be a 2-D (frames, D) array, got shape {shape}")
    if not np.issubdtype(dtype, np.floating):
        raise FeaturesError(f"{who} must be float (frames, D) descriptors, got dtype {dtype}")
    if 0 in shape:
        raise FeaturesError(f"{who} is empty (shape {shape})")
    if frames is not None and shape[0] != frames:
        raise FeaturesError(f"{who} has {shape[0]} rows but the run has {frames} frames (one row per frame, in order: "
                            "is it stale, made before frames were added or removed?)")
    return int(shape[0]), int(shape[1])


def resolve_features(specs: Sequence[str | Path], runs: Sequence[tuple[str, int]]) -> list[np.ndarray]:
    """Descriptors for every run (``(name, frames)``, the test first) from ``--features`` values."""
    paths = feature_paths(specs, runs)
    out = [load_features(p, n, name) for p, (name, n) in zip(paths, runs)]
    dims = {a.shape[1] for a in out}
    if len(dims) > 1:
        lens = ", ".join(f"{name}: {a.shape[1]}" for (name, _), a in zip(runs, out))
        raise FeaturesError(f"--features: descriptor lengths differ between runs ({lens})")
    return out


# --------------------------------------------------------------------------- the descriptor cache

#: the cache's folder ("off" disables it); unset: <cache root>/features
CACHE_ENV = "PLACEMATCH_FEATURE_CACHE"
_OFF = ("off", "0", "no", "false", "none")
#: the entry format: part of every key, so a new format never reads an old entry
CACHE_FORMAT = 1


class FeatureCacheWarning(UserWarning):
    """A cache entry that could not be used or written; the work is done without it."""


def cache_folder(enabled: bool = True) -> Path | None:
    """The descriptor cache's folder, or None when it is off (``enabled=False`` or
    ``$PLACEMATCH_FEATURE_CACHE=off``).

    Raises:
        FeaturesError: ``$PLACEMATCH_FEATURE_CACHE`` set but empty.
        OSError: the folder named by it is a file or not writable (nothing is created).
    """
    if not enabled:
        return None
    env = os.environ.get(CACHE_ENV)
    if env is None:
        folder = cache_root() / "features"
        try:
            check_output_folder(folder, "descriptor cache")
        except OSError as e:  # the default place is a convenience: without it, work uncached
            warnings.warn(f"{e}; descriptors are not cached (set {CACHE_ENV})", FeatureCacheWarning, stacklevel=2)
            return None
        return check_private_folder(folder)
    if not env.strip():
        raise FeaturesError(f"{CACHE_ENV} is set but empty: give the cache's folder, or 'off' to disable it")
    if env.strip().lower() in _OFF:
        return None
    return check_private_folder(check_output_folder(Path(env).expanduser(), CACHE_ENV), CACHE_ENV)


def _not_private(st: os.stat_result, writable_matters: bool = True) -> str | None:
    """Why a cache file or folder with this ``stat`` could hold what another user put there,
    or None. ``writable_matters=False`` for a file inside a checked folder: others cannot
    reach it through a folder only its owner may write (whatever the umask gave the file)."""
    if st.st_uid != os.geteuid():
        return f"it is owned by uid {st.st_uid}, not by you (uid {os.geteuid()})"
    if writable_matters and st.st_mode & 0o022:
        return f"it is writable by group or others (mode {st.st_mode & 0o777:o})"
    return None


def check_private_folder(folder: Path, what: str = "descriptor cache") -> Path:
    """Refuse a cache folder another user could write into, as ssh refuses such a key folder:
    what is read from it is trusted (descriptors decide every match). A folder that does
    not exist yet is made private (0700) by :meth:`FeatureCache.store`."""
    folder = Path(folder)
    for f in (folder, folder / "frames"):
        try:
            st = os.stat(f)
        except FileNotFoundError:
            continue
        except OSError as e:
            raise FeaturesError(f"{what} {f} cannot be checked: {e.strerror or e}") from None
        why = _not_private(st)
        if why:
            raise FeaturesError(
                f"{what} {f} is not private: {why}; another user could plant descriptors there. Fix it with "
                f"`chown -R {os.geteuid()} {f} && chmod -R go-w {f}`, or remove it, or use --no-cache")
    return folder


def _make_private(folder: Path) -> None:
    """Create ``folder`` (and missing parents) for the cache; the folder itself 0700."""
    if not folder.is_dir():
        folder.mkdir(parents=True, exist_ok=True)
        os.chmod(folder, 0o700)


def _code_version(extractor: Any) -> str | None:
    """SHA-256 of what makes ``extractor``'s descriptors of a folder, or None when unknown
    (a registered function or a class from outside this package: its code is not ours to hash)."""
    import inspect

    from . import sequences
    from .descriptors import base

    cls = type(extractor)
    if not cls.__module__.startswith("aligner.descriptors."):  # function extractors live in the package itself
        return None
    h = hashlib.sha256()
    for mod in (inspect.getfile(cls), base.__file__, sequences.__file__):
        h.update(Path(mod).read_bytes())
    h.update(f"numpy {np.__version__} opencv {_opencv_version()}".encode())
    return h.hexdigest()


def _opencv_version() -> str:
    """OpenCV's distribution and version from the installed metadata: importing cv2 for its
    ``__version__`` costs ~40 ms that a command reading every descriptor from here never needs."""
    from importlib.metadata import PackageNotFoundError, version

    for dist in ("opencv-python-headless", "opencv-python", "opencv-contrib-python-headless", "opencv-contrib-python"):
        try:
            return f"{dist} {version(dist)}"
        except PackageNotFoundError:
            continue
    import cv2  # built from source, or another packaging

    return f"cv2 {cv2.__version__}"


class FeatureCache:
    """Descriptors of folders of frames, stored once per content and extractor (see the module)."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)

    def describe_key(self, frames: str, length: int, extractor: Any, size: Sequence[int]) -> dict[str, Any] | None:
        """Everything an entry depends on (``frames``: :func:`aligner.sequences.frames_digest`
        of the ``length`` frames), or None when ``extractor`` is not cacheable."""
        code = _code_version(extractor)
        if code is None:
            return None
        return {"format": CACHE_FORMAT, "frames": frames, "length": int(length), "extractor": extractor.name,
                "conf": extractor.conf, "size": [int(size[0]), int(size[1])], "code": code}

    def path(self, key: dict[str, Any]) -> Path:
        blob = json.dumps(key, sort_keys=True, default=list).encode()
        return self.folder / f"{key['extractor']}-{hashlib.sha256(blob).hexdigest()[:40]}.npz"

    def load(self, key: dict[str, Any]) -> np.ndarray | None:
        """The stored descriptors for ``key``, or None (absent; unreadable or not this key's:
        a warning, the caller recomputes and :meth:`store` replaces it)."""
        path = self.path(key)
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            return None
        except OSError:
            st = None
        why = "it is not a regular file" if st is not None and not stat.S_ISREG(st.st_mode) else (
            _not_private(st, writable_matters=False) if st is not None else None)
        if why:
            warnings.warn(f"descriptor cache entry {path} is not trusted ({why}); recomputed", FeatureCacheWarning,
                          stacklevel=2)
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                stored = json.loads(str(z["key"]))
                desc = z["descriptors"]  # reading the member whole checks its CRC-32
        except FileNotFoundError:
            return None
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
            warnings.warn(f"descriptor cache entry {path} is unreadable ({e}); recomputed", FeatureCacheWarning,
                          stacklevel=2)
            return None
        expected = json.loads(json.dumps(key, default=list))
        if stored != expected or desc.ndim != 2 or len(desc) != key["length"] or desc.dtype != np.float32:
            warnings.warn(f"descriptor cache entry {path} is not the one asked for (shape {desc.shape}, "
                          f"dtype {desc.dtype}); recomputed", FeatureCacheWarning, stacklevel=2)
            return None
        if 0 in desc.shape or not np.isfinite(desc).all():
            # NaN or inf would fail every later command with a message about costs, not the cache
            warnings.warn(f"descriptor cache entry {path} holds non-finite values (or none); recomputed",
                          FeatureCacheWarning, stacklevel=2)
            return None
        return desc

    def store(self, key: dict[str, Any], desc: np.ndarray) -> Path | None:
        """Write the entry whole (temporary file + rename) and return its path; a failure
        (full disk, no permission) is a warning, never the command's failure."""
        path = self.path(key)
        try:
            _make_private(self.folder)
            with atomic_path(path, ".npz") as tmp:
                with open(tmp, "wb") as f:
                    np.savez(f, descriptors=np.ascontiguousarray(desc, dtype=np.float32),
                             key=np.array(json.dumps(key, sort_keys=True, default=list)))
        except OSError as e:
            warnings.warn(f"descriptor cache entry {path} cannot be written ({e}); not cached", FeatureCacheWarning,
                          stacklevel=2)
            return None
        return path


class FrameDigests:
    """Each frame file's SHA-256, remembered beside the descriptor cache so that a folder
    whose files have not changed is not read and hashed again (~20 ms per 200 frames).

    As git's index does: a digest is reused only while the file's size, mtime, ctime and
    inode are all the ones recorded with it. Rewriting a file changes its ctime even when
    its mtime is set back, so a frame rewritten with its old size and mtime still misses.
    A file changed within :data:`RACY_SECONDS` of being recorded could share its recorded
    times (a clock tick), so such files are not recorded: they are read every time until
    they are older. A file system that reports no inode or zero times is never trusted. An
    index that cannot be read is rebuilt; one that cannot be written is skipped (it only
    saves time). The bytes of every file read are checked as :func:`~aligner.sequences.check_images`
    checks them, and a file is recorded only after it passed.
    """

    VERSION = 1
    #: files changed this recently are not recorded (their times may not tell the next change)
    RACY_SECONDS = 2.0

    def __init__(self, cache: str | Path) -> None:
        self.folder = Path(cache) / "frames"

    def _index(self, folder: Path) -> Path:
        where = str(Path(folder).absolute()).encode("utf-8", "surrogateescape")
        return self.folder / f"{hashlib.sha256(where).hexdigest()[:32]}.json"

    @staticmethod
    def _stamp(st: os.stat_result) -> list[int]:
        return [int(st.st_size), int(st.st_mtime_ns), int(st.st_ctime_ns), int(st.st_ino)]

    def _read(self, folder: Path) -> dict[str, list]:
        try:
            data = json.loads(self._index(folder).read_text())
            if data.get("version") == self.VERSION and data.get("folder") == str(Path(folder).absolute()):
                return dict(data["files"])
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            pass
        return {}

    def hash_images(self, folder: Path, threads: int | None = None) -> tuple[list[Path], str]:
        """:func:`aligner.sequences.hash_images`, reading only the files not known unchanged."""
        from .sequences import file_digests, frames_digest, list_images

        paths = list_images(folder)
        known = self._read(folder)
        stamps = [self._stamp(p.stat()) for p in paths]
        digests: list[bytes | None] = [None] * len(paths)
        for i, (p, st) in enumerate(zip(paths, stamps)):
            entry = known.get(p.name)
            if entry and len(entry) == 5 and entry[:4] == st and st[3] and st[1] and st[2]:
                digests[i] = bytes.fromhex(entry[4])
        todo = [i for i, d in enumerate(digests) if d is None]
        for i, d in zip(todo, file_digests([paths[i] for i in todo], threads)):
            digests[i] = d
        if todo:
            # times from before the reads: a file changed since then is recorded with its old
            # times and a new digest, and misses next time (its times differ)
            recent = (time.time() - self.RACY_SECONDS) * 1e9
            files = {p.name: [*st, d.hex()] for p, st, d in zip(paths, stamps, digests)
                     if st[1] < recent and st[2] < recent}
            try:
                _make_private(self.folder)
                write_text_atomic(self._index(folder), json.dumps(
                    {"version": self.VERSION, "folder": str(Path(folder).absolute()), "files": files}))
            except OSError:
                pass
        return paths, frames_digest(paths, digests)


def cached_descriptors(
    cache: FeatureCache | None,
    folder: Path,
    frames: str | None,
    extractor: Any,
    size: Sequence[int],
    describe: Callable[[Path, Callable[[int, bytes], None]], np.ndarray],
) -> tuple[np.ndarray, bool]:
    """The descriptors of ``folder``'s frames: from ``cache`` when it holds them, else
    ``describe(folder, on_bytes)`` (which must pass ``on_bytes`` every file's bytes as it
    decodes them) and stored under the digest of the bytes described -- not of those
    checked earlier, so a frame changed in between is never stored under the old content.

    Returns ``(descriptors, hit)``.
    """
    from .sequences import file_digest, frames_digest, list_images

    paths = list_images(folder)
    key = cache.describe_key(frames, len(paths), extractor, size) if cache is not None and frames else None
    if key is not None:
        desc = cache.load(key)
        if desc is not None:
            return desc, True
    digests: dict[int, bytes] = {}

    def on_bytes(i: int, data: bytes) -> None:
        digests[i] = file_digest(data)

    desc = describe(folder, on_bytes)
    # stored only if every frame listed was described (a folder changed in between is not)
    if key is not None and len(desc) == len(paths) and sorted(digests) == list(range(len(paths))):
        cache.store({**key, "frames": frames_digest(paths, [digests[i] for i in range(len(paths))])}, desc)
    return desc, False


__all__ = ["FeaturesError", "FeaturesWarning", "SAFE_MAGNITUDE", "scale_extreme_rows", "load_features", "resolve_features",
           "feature_paths", "features_header", "CACHE_ENV", "FeatureCache", "FeatureCacheWarning",
           "cache_folder", "cached_descriptors", "check_private_folder"]
