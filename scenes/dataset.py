"""A dataset on disk: plain PNG frames and CSV ground truth, readable without this project.

```
<dataset>/
  dataset.json        generator config, seed, package versions, the list of runs, which is test
  <run>/frames/000000.png ...
  <run>/poses.csv     frame,t,s,x,y,z,yaw,lateral_offset
  <run>/run.json      condition, speed profile, camera
```

A run is written into a hidden temporary folder beside its final place and renamed
when complete, so a run folder either holds a whole run or does not exist. A loader
only accepts folders whose ``run.json`` says ``"complete": true``.
"""
from __future__ import annotations

import csv
import errno
import io
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

import placematch_io

POSE_FIELDS = ("frame", "t", "s", "x", "y", "z", "yaw", "lateral_offset")
DATASET_FILE = "dataset.json"
RUN_FILE = "run.json"
POSES_FILE = "poses.csv"
FRAMES_DIR = "frames"


class DatasetError(ValueError):
    """A dataset folder that is missing, incomplete or inconsistent; the message names it."""


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to a temporary file beside ``path`` and rename it into place (umask's mode)."""
    placematch_io.write_json_atomic(path, data)


def write_frame(path: Path, rgb: np.ndarray) -> None:
    """Write one ``(H, W, 3)`` uint8 RGB frame as PNG, atomically: a frame file on disk is
    always whole, so an interrupted run resumes from the frames it finds. A full disk is a
    :class:`placematch_io.NoSpaceError` naming the frame (libpng only says "Write Error")."""
    import cv2

    ok, png = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise DatasetError(f"could not encode frame {path} as PNG")
    placematch_io.write_bytes_atomic(path, png.tobytes())


def write_poses(path: Path, poses: np.ndarray) -> None:
    """Write an ``(n, 8)`` pose table (columns :data:`POSE_FIELDS`) as CSV."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != len(POSE_FIELDS):
        raise DatasetError(f"poses must be (n, {len(POSE_FIELDS)}), got {poses.shape}")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(POSE_FIELDS)
    for row in poses:
        # repr-free fixed formatting keeps files byte-identical across runs
        w.writerow([str(int(row[0]))] + [f"{v:.6f}" for v in row[1:]])
    placematch_io.write_text_atomic(path, buf.getvalue())


#: columns a converted real dataset (``dataset.json`` with ``real``) leaves NaN where its
#: source does not tell (route coordinate, position); see :mod:`placeenv.realdata`
UNKNOWN_IN_REAL = ("s", "x", "y")


def read_poses(path: Path, unknown: Sequence[str] = ()) -> np.ndarray:
    """Read a ``poses.csv`` into an ``(n, 8)`` float array (column order :data:`POSE_FIELDS`).

    Every value must be a finite number (NaN would silently change every table computed
    from the poses), except NaN in the ``unknown`` columns, and the ``frame`` column the
    indices 0, 1, ... in order; an error names the file, the line and the column.
    """
    path = Path(path)
    rows = []
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            header = next(reader)
            if tuple(header) != POSE_FIELDS:
                raise DatasetError(f"poses file {path} has columns {header}, expected {list(POSE_FIELDS)}")
            for r in reader:
                if not r:
                    continue
                where = f"poses file {path}, line {reader.line_num}"
                if len(r) != len(POSE_FIELDS):
                    raise DatasetError(f"{where}: {len(r)} fields, expected {len(POSE_FIELDS)}")
                row = []
                for name, cell in zip(POSE_FIELDS, r):
                    try:
                        v = float(cell)
                    except ValueError:
                        raise DatasetError(f"{where}: {name} {cell!r:.30} is not a number") from None
                    if not np.isfinite(v) and not (np.isnan(v) and name in unknown):
                        raise DatasetError(f"{where}: {name} is {cell.strip()!r}, not a finite number")
                    row.append(v)
                if row[0] != len(rows):
                    raise DatasetError(f"{where}: frame {_cell_text(r[0])} where frame {len(rows)} was expected "
                                       "(frames are numbered 0, 1, ... in order)")
                rows.append(row)
    except (OSError, StopIteration, UnicodeDecodeError, csv.Error) as e:
        raise DatasetError(f"poses file {path} cannot be read: {e}") from None
    return np.asarray(rows, dtype=np.float64).reshape(-1, len(POSE_FIELDS))


def _cell_text(cell: str) -> str:
    return repr(cell.strip())[:30]


@dataclass(frozen=True)
class Run:
    """One traversal of the route on disk."""

    name: str
    path: Path
    meta: dict[str, Any]
    poses: np.ndarray  # (n, 8), columns POSE_FIELDS

    def __len__(self) -> int:
        return len(self.poses)

    def column(self, name: str) -> np.ndarray:
        return self.poses[:, POSE_FIELDS.index(name)]

    @property
    def s(self) -> np.ndarray:
        """Arc length along the route (m) of every frame."""
        return self.column("s")

    @property
    def xy(self) -> np.ndarray:
        """``(n, 2)`` positions in metres."""
        return self.poses[:, 3:5]

    def frame_paths(self) -> list[Path]:
        return [self.path / FRAMES_DIR / f"{int(i):06d}.png" for i in self.poses[:, 0]]

    def images(self, gray: bool = False) -> np.ndarray:
        """All frames as ``(n, H, W, 3)`` RGB uint8 (or ``(n, H, W)`` gray)."""
        import cv2

        out = []
        for p in self.frame_paths():
            im = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR)
            if im is None:
                raise DatasetError(f"frame {p} cannot be read")
            out.append(im if gray else im[..., ::-1])
        return np.ascontiguousarray(np.stack(out))


@dataclass(frozen=True)
class Dataset:
    """A generated dataset: its config and its complete runs."""

    root: Path
    meta: dict[str, Any]
    runs: dict[str, Run]

    @property
    def test(self) -> str:
        """Name of the test run (the new experience)."""
        return self.meta["test"]

    @property
    def references(self) -> list[str]:
        """Names of the reference runs (the earlier experiences), in order."""
        return [r for r in self.meta["runs"] if r != self.test]

    def __getitem__(self, name: str) -> Run:
        return self.runs[name]


def is_complete_run(path: Path) -> bool:
    f = Path(path) / RUN_FILE
    if not f.is_file():
        return False
    try:
        meta = json.loads(f.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(meta, dict) and meta.get("complete") is True


def load_run(path: Path, unknown: Sequence[str] = ()) -> Run:
    """Load one complete run folder; an incomplete or broken one is an error naming it
    (``unknown``: pose columns that may be NaN, see :func:`read_poses`)."""
    path = Path(path)
    if not is_complete_run(path):
        raise DatasetError(f"run folder {path} is not a complete run (no run.json marked complete)")
    try:
        meta = json.loads((path / RUN_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise DatasetError(f"run file {path / RUN_FILE} cannot be read: {e}") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"run file {path / RUN_FILE}: expected a JSON object")
    poses = read_poses(path / POSES_FILE, unknown)
    n = meta.get("num_frames", len(poses))
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise DatasetError(f"run file {path / RUN_FILE}: field 'num_frames' must be a count of frames, got {n!r:.30}")
    if len(poses) != n:
        raise DatasetError(f"run {path}: poses.csv has {len(poses)} rows, run.json says {n} frames")
    missing = [p.name for p in Run(path.name, path, meta, poses).frame_paths() if not p.is_file()]
    if missing:
        raise DatasetError(f"run {path}: {len(missing)} frames missing, e.g. {missing[0]}")
    return Run(path.name, path, meta, poses)


def load_dataset(root: str | Path) -> Dataset:
    """Load a dataset folder written by :mod:`scenes`.

    Raises:
        DatasetError: no ``dataset.json``, or a run it lists is missing or incomplete.
    """
    root = Path(root)
    f = root / DATASET_FILE
    if not f.is_file():
        # the resume hint only where a generation left its traces (partial or finished runs)
        started = root.is_dir() and any(
            (p.name.startswith(".") and ".partial" in p.name) or (p / RUN_FILE).is_file() for p in root.iterdir())
        hint = " (its generation has not finished: run the same `placematch generate` again to resume)" if started else ""
        raise DatasetError(f"dataset folder {root} has no {DATASET_FILE}{hint}")
    try:
        meta = placematch_io.read_dataset_meta(root)  # the one schema every reader checks
    except placematch_io.DatasetSchemaError as e:
        raise DatasetError(str(e)) from None
    for name in meta["runs"]:
        if (root / name).exists() and not placematch_io.inside(root, root / name):
            raise DatasetError(f"{f}: run {name!r} is a link to {(root / name).resolve()}, outside the dataset; "
                               "not reading it")
    unknown = UNKNOWN_IN_REAL if "real" in meta else ()
    runs = {name: load_run(root / name, unknown) for name in meta["runs"]}
    return Dataset(root, meta, runs)


PARTIAL_FILE = "partial.json"  # inside a partial run folder: what its frames were rendered for


class RunWriter:
    """Writes one run atomically: into ``<root>/.<name>.partial`` and renamed at the end.

    Use as a context manager; on an exception the partial folder is removed and nothing
    appears under the run's name::

        with RunWriter(root, "day", meta) as w:
            for frame in frames:
                w.add_frame(rgb)
            w.set_poses(poses)

    With ``resume=True`` a partial folder left by a killed process (``kill -9``, power
    loss) is kept when it was started for the same ``meta``: its frames are whole (each
    written by :func:`write_frame`, temporary file + rename), so only
    :meth:`missing_frames` need rendering. A partial folder for other ``meta`` is
    discarded. Frames may be written by other processes straight into
    :attr:`frames_dir`; :meth:`adopt_frames` then counts them. One writer per run at a
    time: ``scenes.generate`` holds a lock on the dataset folder while it writes.
    """

    def __init__(self, root: Path, name: str, meta: dict[str, Any], resume: bool = False) -> None:
        self.root = Path(root)
        self.name = name
        self.meta = dict(meta)
        self.final = self.root / name
        self.resume = resume
        self.tmp: Path | None = None
        self._count = 0
        self._poses: np.ndarray | None = None

    @property
    def partial_dir(self) -> Path:
        return self.root / f".{self.name}.partial"

    def _same_meta(self, folder: Path) -> bool:
        try:
            recorded = json.loads((folder / PARTIAL_FILE).read_text())
        except (OSError, ValueError):
            return False
        return recorded == json.loads(json.dumps(self.meta, sort_keys=True))

    def __enter__(self) -> "RunWriter":
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = self.partial_dir
        if (tmp.exists() or tmp.is_symlink()) and not is_our_partial(tmp):
            # a folder of that name that no RunWriter made (the user's): never deleted
            raise DatasetError(f"{tmp} exists but is not a partial run placematch made (no {PARTIAL_FILE} in it); "
                               "not deleting it: move it away to generate run " + repr(self.name))
        if tmp.exists() and not (self.resume and self._same_meta(tmp)):
            shutil.rmtree(tmp)
        if not tmp.exists():
            # built under a private name and renamed, so a partial folder always has its partial.json
            fresh = placematch_io.make_temp_dir(self.root, f".{self.name}.new-")
            (fresh / FRAMES_DIR).mkdir()
            write_json_atomic(fresh / PARTIAL_FILE, self.meta)
            os.rename(fresh, tmp)
        self.tmp = tmp
        return self

    def frame_path(self, index: int) -> Path:
        assert self.tmp is not None, "RunWriter used outside its with-block"
        return self.tmp / FRAMES_DIR / f"{index:06d}.png"

    def missing_frames(self, n: int) -> list[int]:
        """Indices in ``0..n-1`` with no frame file yet."""
        return [i for i in range(n) if not self.frame_path(i).is_file()]

    def add_frame(self, rgb: np.ndarray) -> None:
        """Append one ``(H, W, 3)`` uint8 RGB frame as PNG."""
        write_frame(self.frame_path(self._count), rgb)
        self._count += 1

    def set_poses(self, poses: np.ndarray) -> None:
        self._poses = np.asarray(poses, dtype=np.float64)

    @property
    def frames_dir(self) -> Path:
        """The temporary frames folder, for frames written by other processes."""
        assert self.tmp is not None, "RunWriter used outside its with-block"
        return self.tmp / FRAMES_DIR

    def adopt_frames(self, n: int) -> None:
        """Count frames ``0..n-1`` written straight into :attr:`frames_dir` (e.g. by workers)."""
        missing = self.missing_frames(n)
        if missing:
            raise DatasetError(f"run {self.name}: {len(missing)} of {n} frames were not written, e.g. frame {missing[0]}")
        self._count = n

    def discard_temporaries(self) -> None:
        """Remove the temporary files of frame writes a signal or kill interrupted (whole
        frames stay, for a resume)."""
        for leftover in self.frames_dir.glob(".*"):
            leftover.unlink(missing_ok=True)

    def abort(self) -> None:
        """Drop the temporary folder: nothing appears under the run's name."""
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)

    def __exit__(self, exc_type, exc, tb) -> None:
        assert self.tmp is not None
        if exc_type is not None:
            if is_no_space(exc):
                self.discard_temporaries()  # whole frames stay: the resume after freeing space needs only the rest
            else:
                shutil.rmtree(self.tmp, ignore_errors=True)
            return
        try:
            if self._poses is None or len(self._poses) != self._count:
                raise DatasetError(
                    f"run {self.name}: {self._count} frames written but "
                    f"{0 if self._poses is None else len(self._poses)} poses"
                )
            self.discard_temporaries()
            write_poses(self.tmp / POSES_FILE, self._poses)
            meta = {**self.meta, "name": self.name, "num_frames": self._count, "complete": True}
            write_json_atomic(self.tmp / RUN_FILE, meta)
            (self.tmp / PARTIAL_FILE).unlink()
            if self.final.exists():
                shutil.rmtree(self.final)
            os.replace(self.tmp, self.final)
        except BaseException as e:
            if is_no_space(e) and (self.tmp / PARTIAL_FILE).is_file():
                self.discard_temporaries()  # the disk filled while finishing: the frames stay for a resume
            else:
                shutil.rmtree(self.tmp, ignore_errors=True)
            raise


def is_no_space(e: BaseException | None) -> bool:
    """Is ``e`` (or what it was raised from) a full disk or quota?"""
    seen = 0
    while e is not None and seen < 10:
        if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        e, seen = e.__cause__ or e.__context__, seen + 1
    return False


def is_our_partial(folder: Path) -> bool:
    """A temporary run folder a :class:`RunWriter` made: a real folder holding a
    ``partial.json`` object (written before the folder got its name). Anything else of a
    matching name is someone else's and is never deleted."""
    if folder.is_symlink() or not folder.is_dir():
        return False
    try:
        return isinstance(json.loads((folder / PARTIAL_FILE).read_text()), dict)
    except (OSError, ValueError):
        return False


def partial_runs(root: Path) -> Iterator[Path]:
    """Leftover temporary folders of interrupted runs (safe to delete; resumable by
    :class:`RunWriter` with ``resume=True``)."""
    root = Path(root)
    for pattern in (".*.partial", ".*.partial-*", ".*.new-*"):
        yield from (p for p in root.glob(pattern) if is_our_partial(p))
