"""Ground truth from files: correspondence CSV, VPR-Bench ``ground_truth_new.npy``, positions CSV.

Every reader returns an :class:`aligner.metrics.GroundTruth` for one test run against N
reference runs of any lengths; a malformed file is a :class:`TruthFileError` naming the
file and the row (1-based line number for CSV, row index for ``.npy``).

Formats (:func:`load_truth` tells them apart by suffix and header):

- **correspondence CSV** -- columns ``test_frame`` and ``ref_frame`` (aliases ``query``,
  ``ref_frames``, ``match``), optional ``ref`` (reference name or index; needed with more
  than one reference). A frame is an index (0-based) or a file name of that run. One row
  may list several reference frames (``12;13;14``), and a test frame may have several
  rows. Test frames never listed have no true match. Correct within ``tolerance`` frames
  of a listed frame (default :data:`DEFAULT_TOLERANCE_FRAMES`).
- **VPR-Bench** ``ground_truth_new.npy`` -- an object array of rows ``[query_index,
  [ref_index, ...]]`` (or one list per query), one reference. The lists already hold
  every correct frame, so the default extra tolerance is 0.
- **positions CSV** -- per frame ``x, y`` in metres (also ``easting, northing``) or
  ``lat, lon`` in degrees (also ``latitude, longitude``), converted to metres by a local
  equirectangular projection around the mean of *all* runs' positions (one origin, so
  runs stay comparable; error below 0.1 % over a few km). Optional ``run`` column (the
  run's folder name) and ``frame`` column (index or file name); without ``frame`` rows
  are in frame order. Correct within ``tolerance_m`` metres
  (default :data:`DEFAULT_TOLERANCE_M`) of the test frame's position.
"""
from __future__ import annotations

import csv
import pickle
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .metrics import GroundTruth, GroundTruthError

#: frames; the common ±2 of VPR-Bench's Gardens Point / Nordland truth
DEFAULT_TOLERANCE_FRAMES = 2.0
#: metres, for positions
DEFAULT_TOLERANCE_M = 5.0
#: mean Earth radius (IUGG), metres
EARTH_RADIUS_M = 6_371_008.8

TEST_COLUMNS = ("test_frame", "test", "query", "query_frame")
REF_FRAME_COLUMNS = ("ref_frame", "ref_frames", "reference_frame", "reference_frames", "match", "matches")
REF_COLUMNS = ("ref", "reference", "ref_run", "reference_run")
XY_COLUMNS = (("x", "y"), ("easting", "northing"), ("utm_easting", "utm_northing"))
GEO_COLUMNS = (("lat", "lon"), ("latitude", "longitude"), ("lat", "lng"))


class TruthFileError(GroundTruthError):
    """A ground-truth file that cannot be read; the message names the file and the row."""


@dataclass(frozen=True)
class RunFrames:
    """What a truth file is checked against: a run's name and its frame file names, in order."""

    name: str
    names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.names)

    @classmethod
    def of_length(cls, name: str, n: int) -> "RunFrames":
        return cls(name, tuple(f"frame_{k:06d}" for k in range(n)))

    def index(self, cell: str, where: str) -> int:
        """A frame given as an index or a file name (with or without suffix) -> its index."""
        cell = cell.strip()
        if re.fullmatch(r"[+-]?\d+", cell):
            k = int(cell)
            if not 0 <= k < len(self):
                raise TruthFileError(f"{where}: frame {k} is outside run {self.name!r} (0..{len(self) - 1})")
            return k
        lookup = self._lookup()
        if cell in lookup:
            return lookup[cell]
        raise TruthFileError(f"{where}: {cell!r} is neither a frame index nor a file of run {self.name!r}")

    def _lookup(self) -> dict[str, int]:
        table = self.__dict__.get("_table")
        if table is None:
            table = {}
            for k, n in enumerate(self.names):
                table.setdefault(Path(n).stem, k)
                table[n] = k
            object.__setattr__(self, "_table", table)
        return table


# --------------------------------------------------------------------------- CSV helpers


def _read_csv(path: Path) -> tuple[list[str], list[tuple[int, dict[str, str]]]]:
    """Header (lower-case, stripped) and ``(line number, row)`` pairs; blank lines skipped."""
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:  # -sig: spreadsheets' byte-order mark
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None:
                raise TruthFileError(f"truth file {path} is empty")
            header = [h.strip().lower() for h in header]
            rows = []
            for row in reader:
                if not row or all(not c.strip() for c in row):
                    continue
                if len(row) != len(header):
                    raise TruthFileError(
                        f"truth file {path}, line {reader.line_num}: {len(row)} fields, the header has {len(header)}"
                    )
                rows.append((reader.line_num, dict(zip(header, row))))
    except UnicodeDecodeError as e:
        raise TruthFileError(f"truth file {path} is not a text CSV ({e.reason})") from None
    except csv.Error as e:
        raise TruthFileError(f"truth file {path} is not a valid CSV: {e}") from None
    if not rows:
        raise TruthFileError(f"truth file {path} has a header but no rows")
    return header, rows


def _pick(header: Sequence[str], names: Iterable[str]) -> str | None:
    return next((n for n in names if n in header), None)


def _float(cell: str, where: str, what: str) -> float:
    try:
        v = float(cell)
    except ValueError:
        raise TruthFileError(f"{where}: {what} {cell!r} is not a number") from None
    if not np.isfinite(v):
        raise TruthFileError(f"{where}: {what} {cell!r} is not finite")
    return v


def _reference_index(cell: str | None, refs: Sequence[RunFrames], where: str) -> int:
    if cell is None:
        if len(refs) > 1:
            raise TruthFileError(f"{where}: {len(refs)} references but the file has no 'ref' column saying which")
        return 0
    cell = cell.strip()
    names = [r.name for r in refs]
    if cell in names:
        return names.index(cell)
    if re.fullmatch(r"\d+", cell) and int(cell) < len(refs):
        return int(cell)
    raise TruthFileError(f"{where}: reference {cell!r} is not one of {names} (or an index 0..{len(refs) - 1})")


# --------------------------------------------------------------------------- readers


def read_correspondence(
    path: str | Path, test: RunFrames, refs: Sequence[RunFrames], tolerance: float = DEFAULT_TOLERANCE_FRAMES
) -> GroundTruth:
    """Frame correspondences (see the module docstring) -> sets ground truth."""
    path = Path(path)
    header, rows = _read_csv(path)
    tcol, fcol, rcol = _pick(header, TEST_COLUMNS), _pick(header, REF_FRAME_COLUMNS), _pick(header, REF_COLUMNS)
    if tcol is None or fcol is None:
        raise TruthFileError(
            f"truth file {path}: a correspondence CSV needs columns test_frame and ref_frame; it has {header}"
        )
    sets: list[list[list[int]]] = [[[] for _ in range(len(test))] for _ in refs]
    for line, row in rows:
        where = f"truth file {path}, line {line}"
        j = test.index(row[tcol], where)
        i = _reference_index(row.get(rcol) if rcol else None, refs, where)
        cells = [c for c in re.split(r"[;|\s]+", row[fcol].strip()) if c]
        if not cells:
            raise TruthFileError(f"{where}: no reference frame in column {fcol!r}")
        sets[i][j].extend(refs[i].index(c, where) for c in cells)
    return _sets_truth(sets, tolerance, path)


class _Token:
    """Stands for ``numpy.ndarray`` inside a truth pickle: an argument of ``_reconstruct``,
    never callable (``ndarray(shape)`` from a file could allocate any size)."""

    def __reduce__(self):  # pragma: no cover - never pickled
        raise TypeError("not picklable")


_NDARRAY = _Token()
#: dtype kinds an element array may have: bool, integers, floats, objects (lists) -- no
#: structured, string or void dtypes, whose setstate paths are not needed for truth files
_DTYPE_KINDS = frozenset("biufO")


def _safe_reconstruct(subtype: object, shape: object, code: object) -> np.ndarray:
    """``numpy._core.multiarray._reconstruct`` only as ``ndarray.__reduce__`` calls it: an
    empty array that the pickle's BUILD then fills (its data bounded by the file's size)."""
    if subtype is not _NDARRAY or shape != (0,) or code != b"b":
        raise pickle.UnpicklingError(f"_reconstruct{(subtype, shape, code)!r} is not how numpy pickles an array")
    return np.ndarray((0,), dtype=np.uint8)


def _safe_dtype(spec: object, align: object = False, copy: object = True) -> np.dtype:
    if not isinstance(spec, str) or len(spec) > 8:
        raise pickle.UnpicklingError(f"dtype {spec!r} is not a plain numeric or object dtype")
    try:
        dt = np.dtype(spec)
    except TypeError:
        raise pickle.UnpicklingError(f"dtype {spec!r} is not a dtype") from None
    if dt.kind not in _DTYPE_KINDS or dt.fields is not None or dt.subdtype is not None:
        raise pickle.UnpicklingError(f"dtype {spec!r} is not a plain numeric or object dtype")
    return np.dtype(spec, align=bool(align), copy=bool(copy))


#: every global a truth pickle may name; numpy 1.x writes numpy.core, numpy 2.x numpy._core
_ALLOWED_GLOBALS: dict[tuple[str, str], object] = {
    ("numpy.core.multiarray", "_reconstruct"): _safe_reconstruct,
    ("numpy._core.multiarray", "_reconstruct"): _safe_reconstruct,
    ("numpy", "ndarray"): _NDARRAY,
    ("numpy", "dtype"): _safe_dtype,
}


class _TruthUnpickler(pickle.Unpickler):
    """Builds only numpy arrays and the plain values pickle makes without a global (lists,
    ints, floats, strings): nothing in the file can name a function to call."""

    def find_class(self, module: str, name: str) -> object:
        try:
            return _ALLOWED_GLOBALS[(module, name)]
        except KeyError:
            hint = (" (numpy scalars inside the lists: save them as plain ints, e.g. "
                    "[int(i) for i in refs], or as arrays)") if name == "scalar" else ""
            raise pickle.UnpicklingError(
                f"it names {module}.{name}, and only numpy arrays of lists and integers are read{hint}") from None


def load_npy_restricted(path: str | Path) -> np.ndarray:
    """A ``.npy`` file as an array, never running code from it.

    Numeric arrays are read as ``np.load(allow_pickle=False)`` reads them, after checking
    that the file holds the bytes its header claims (a forged header cannot allocate more
    than the file's size). Object arrays (VPR-Bench's lists) go through
    :class:`_TruthUnpickler`. Any other file is a :class:`TruthFileError` naming it.
    """
    path = Path(path)
    fmt = np.lib.format
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            version = fmt.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = fmt.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, fortran, dtype = fmt.read_array_header_2_0(f)
            else:
                raise ValueError(f"unsupported .npy format version {version}")
            if not dtype.hasobject:
                count = int(np.prod(shape, dtype=object))
                if count * dtype.itemsize > size - f.tell():
                    raise ValueError(f"its header claims shape {shape} of {dtype}, more than the file holds")
                f.seek(0)
                return fmt.read_array(f, allow_pickle=False)
            if dtype != np.dtype(object):
                raise ValueError(f"dtype {dtype} mixes objects with other fields")
            arr = _TruthUnpickler(f).load()
    except OSError as e:
        raise TruthFileError(f"truth file {path} cannot be read: {e.strerror or e}") from None
    except Exception as e:  # noqa: BLE001 - numpy's header parser (tokenize, ast) and ndarray's
        # setstate raise many types on a damaged file; each is this file's fault, named as such
        raise TruthFileError(f"truth file {path} is not a readable .npy file: {e or type(e).__name__}") from None
    if not isinstance(arr, np.ndarray) or arr.shape != tuple(shape):
        raise TruthFileError(f"truth file {path} is not a readable .npy file: its data is not the array its header describes")
    return arr


def _int_list(value: object, where: str, what: str) -> list[int]:
    """A truth cell as integers: an int, or a flat list / tuple / 1-d array of them."""
    if isinstance(value, np.ndarray):
        if value.ndim > 1:
            raise TruthFileError(f"{where}: {what} {value.tolist()!r:.80} is not a flat list of integers")
        value = value.tolist()
    items = list(value) if isinstance(value, (list, tuple)) else [value]
    out = []
    for v in items:
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise TruthFileError(f"{where}: {what} {value!r:.80} are not numbers")
        if isinstance(v, float) and not (np.isfinite(v) and v == int(v)):
            raise TruthFileError(f"{where}: {what} {value!r:.80} are not integers")
        out.append(int(v))
    return out


def read_vprbench(
    path: str | Path, test: RunFrames, refs: Sequence[RunFrames], tolerance: float = 0.0
) -> GroundTruth:
    """VPR-Bench's ``ground_truth_new.npy`` (query -> list of reference indices) -> sets ground truth."""
    path = Path(path)
    if len(refs) != 1:
        raise TruthFileError(f"truth file {path}: VPR-Bench ground truth is for one reference, got {len(refs)}")
    # VPR-Bench stores lists in an object array, which np.load reads only with pickle (and
    # so runs whatever the file names); the restricted reader admits arrays and lists only
    data = load_npy_restricted(path)
    if data.ndim == 2 and data.shape[1] == 2:
        pairs = [(data[r, 0], data[r, 1]) for r in range(len(data))]
    elif data.ndim == 1:
        pairs = [(r, data[r]) for r in range(len(data))]
    else:
        raise TruthFileError(
            f"truth file {path}: expected rows [query_index, [ref_indices]] (shape (n, 2)) or one list per query, "
            f"got shape {data.shape}"
        )
    sets: list[list[int]] = [[] for _ in range(len(test))]
    n_ref = len(refs[0])
    for r, (q, matches) in enumerate(pairs):
        where = f"truth file {path}, row {r}"
        qs = _int_list(q, where, "query index") if not isinstance(q, (list, tuple, np.ndarray)) else None
        if qs is None or len(qs) != 1:
            raise TruthFileError(f"{where}: query index {q!r:.80} is not a number")
        if not 0 <= qs[0] < len(test):
            raise TruthFileError(f"{where}: query index {q!r} is outside the test run (0..{len(test) - 1})")
        vals = _int_list(matches, where, "reference indices")
        if vals and (min(vals) < 0 or max(vals) >= n_ref):
            raise TruthFileError(
                f"{where}: reference indices {vals[:8]} are not all integers in 0..{n_ref - 1}"
            )
        sets[qs[0]].extend(vals)
    return _sets_truth([sets], tolerance, path)


@dataclass(frozen=True)
class Positions:
    """Raw positions of one run: ``(n, 2)`` metres (``geo=False``) or (lat, lon) degrees."""

    values: np.ndarray
    geo: bool


def read_positions(path: str | Path, runs: Sequence[RunFrames], run_name: str | None = None) -> dict[str, Positions]:
    """Per-run positions from a CSV, checked against each run's frames.

    With a ``run`` column the file may hold several of ``runs`` (rows of others are an
    error); without one it is the positions of ``run_name`` (or of the only run given).
    Every frame of every run it names needs exactly one position.
    """
    path = Path(path)
    header, rows = _read_csv(path)
    pair = next((p for p in XY_COLUMNS if all(c in header for c in p)), None)
    geo = pair is None
    if geo:
        pair = next((p for p in GEO_COLUMNS if all(c in header for c in p)), None)
    if pair is None:
        raise TruthFileError(f"truth file {path}: a positions CSV needs columns x,y (metres) or lat,lon; it has {header}")
    by_name = {r.name: r for r in runs}
    rcol = "run" if "run" in header else None
    fcol = _pick(header, ("frame", "name", "file", "image"))
    if rcol is None:
        name = run_name or (runs[0].name if len(runs) == 1 else None)
        if name is None:
            raise TruthFileError(f"truth file {path}: positions of several runs need a 'run' column ({list(by_name)})")
    collected: dict[str, dict[int, np.ndarray]] = {}
    for line, row in rows:
        where = f"truth file {path}, line {line}"
        name = row[rcol].strip() if rcol else name
        if name not in by_name:
            raise TruthFileError(f"{where}: run {name!r} is not one of {list(by_name)}")
        frames = collected.setdefault(name, {})
        k = by_name[name].index(row[fcol], where) if fcol else len(frames)
        if k in frames:
            raise TruthFileError(f"{where}: a second position for frame {k} of run {name!r}")
        a, b = (_float(row[c], where, c) for c in pair)
        if geo and not (-90 <= a <= 90 and -180 <= b <= 360):
            raise TruthFileError(f"{where}: ({a}, {b}) is not a latitude/longitude in degrees")
        frames[k] = np.array([a, b])
    out = {}
    for name, frames in collected.items():
        n = len(by_name[name])
        missing = [k for k in range(n) if k not in frames]
        if missing or len(frames) != n:
            raise TruthFileError(
                f"truth file {path}: run {name!r} has {n} frames but positions for {len(frames)}"
                + (f" (first missing: frame {missing[0]})" if missing else "")
            )
        out[name] = Positions(np.stack([frames[k] for k in range(n)]), geo)
    return out


def to_metres(positions: Sequence[Positions]) -> list[np.ndarray]:
    """Metres for every run; lat/lon through one local equirectangular projection for all."""
    kinds = {p.geo for p in positions}
    if len(kinds) > 1:
        raise TruthFileError("positions mix metres (x, y) and degrees (lat, lon) between runs")
    if kinds != {True}:
        return [np.asarray(p.values, dtype=np.float64) for p in positions]
    allv = np.concatenate([p.values for p in positions])
    lat0, lon0 = np.radians(allv.mean(axis=0))
    out = []
    for p in positions:
        lat, lon = np.radians(p.values[:, 0]), np.radians(p.values[:, 1])
        dlon = (lon - lon0 + np.pi) % (2 * np.pi) - np.pi  # across the antimeridian too
        out.append(np.stack([EARTH_RADIUS_M * dlon * np.cos(lat0), EARTH_RADIUS_M * (lat - lat0)], axis=1))
    return out


def positions_truth(
    positions: dict[str, Positions], test: RunFrames, refs: Sequence[RunFrames], tolerance_m: float = DEFAULT_TOLERANCE_M
) -> GroundTruth:
    """Metric ground truth from per-run positions (every run needs them)."""
    missing = [r.name for r in [test, *refs] if r.name not in positions]
    if missing:
        raise TruthFileError(f"no positions for run(s) {missing}; positions are given for {sorted(positions)}")
    metres = to_metres([positions[r.name] for r in [test, *refs]])
    return GroundTruth.from_positions(metres[0], metres[1:], tolerance_m)


def _sets_truth(sets: list[list[list[int]]], tolerance: float, path: Path) -> GroundTruth:
    gt = GroundTruth.from_sets(sets, tolerance)
    if not gt.has_true_match().any():
        raise TruthFileError(f"truth file {path} gives no test frame a true match")
    return gt


def judge_one(gt: GroundTruth, j: int, ref: int, frame: int) -> tuple[float, bool]:
    """One decision: (error, correct) of matching test frame ``j`` to ``frame`` of ``ref``.

    The error is in the truth's unit: metres for metric truth, else frames to the nearest
    true frame (``inf`` where the reference holds none). Same verdict as :meth:`GroundTruth.is_correct`.
    """
    if gt.is_metric:
        err = float(np.linalg.norm(gt.ref_pos[ref][frame] - gt.test_pos[j]))
    elif gt.kind == "sets":
        indptr, indices = gt.sets[ref]
        true = indices[indptr[j] : indptr[j + 1]]
        err = float(np.abs(true - frame).min()) if len(true) else float("inf")
    else:
        t = int(gt.true_frame[ref, j])
        err = float(abs(frame - t)) if t >= 0 else float("inf")
    return err, bool(err <= gt.tolerance)


def truth_errors(gt: GroundTruth) -> np.ndarray:
    """``(m, N)``: per test frame and reference, the error of the true frame (``inf``: none there)."""
    if gt.is_metric:
        return np.stack([np.linalg.norm(r[gt.true_frame[i]] - gt.test_pos, axis=1) for i, r in enumerate(gt.ref_pos)], 1)
    return np.where(gt.true_frame.T >= 0, 0.0, np.inf)


def detect_format(path: str | Path) -> str:
    """``"vprbench"``, ``"correspondence"`` or ``"positions"``, from the suffix and the header."""
    path = Path(path)
    if not path.is_file():
        raise TruthFileError(f"truth file {path} does not exist")
    if path.suffix.lower() == ".npy":
        return "vprbench"
    header, _ = _read_csv(path)
    if _pick(header, TEST_COLUMNS) and _pick(header, REF_FRAME_COLUMNS):
        return "correspondence"
    if any(all(c in header for c in p) for p in XY_COLUMNS + GEO_COLUMNS):
        return "positions"
    raise TruthFileError(
        f"truth file {path}: columns {header} are neither a correspondence (test_frame, ref_frame) "
        "nor positions (x, y or lat, lon)"
    )


def load_truth(
    path: str | Path,
    test: RunFrames,
    refs: Sequence[RunFrames],
    tolerance: float | None = None,
    tolerance_m: float | None = None,
) -> GroundTruth:
    """Any supported truth file for ``test`` against ``refs``; tolerances default by format."""
    fmt = detect_format(path)
    if fmt == "vprbench":
        return read_vprbench(path, test, refs, 0.0 if tolerance is None else tolerance)
    if fmt == "correspondence":
        return read_correspondence(path, test, refs, DEFAULT_TOLERANCE_FRAMES if tolerance is None else tolerance)
    positions = read_positions(path, [test, *refs])
    return positions_truth(positions, test, refs, DEFAULT_TOLERANCE_M if tolerance_m is None else tolerance_m)


__all__ = [
    "DEFAULT_TOLERANCE_FRAMES", "DEFAULT_TOLERANCE_M", "Positions", "RunFrames", "TruthFileError",
    "detect_format", "judge_one", "load_npy_restricted", "load_truth", "truth_errors", "positions_truth", "read_correspondence", "read_positions",
    "read_vprbench", "to_metres",
]
