"""The project's one writer: files and folders that appear whole or not at all, with the umask's mode.

``aligner`` and ``scenes`` must not import each other, yet both write datasets, caches
and results; this leaf package (standard library only, no knowledge of either) is what
they share, so there is one writer and not one per package:

- :func:`atomic_path` / :func:`write_bytes_atomic` / :func:`write_text_atomic` /
  :func:`write_json_atomic`: a temporary file beside the target, renamed onto it;
- :func:`make_temp_dir`: a temporary folder with the mode ``mkdir`` would give it;
- :class:`OutputSet`: a whole folder of outputs written into a temporary sibling and
  renamed into place at the end (a failed command leaves the previous set untouched;
  temporaries of killed runs are removed by the next run);
- :func:`check_output_folder`: is an output folder usable, without creating anything, and
  (with the names a command writes) may the command write there (its manifest, its inputs);
- :func:`cache_root`: the one cache folder (generated scenarios, described frames);
- a full disk is reported as :class:`NoSpaceError` ("no space left on the device of X").

Temporary files come from :func:`tempfile.mkstemp` / :func:`~tempfile.mkdtemp`, which
make them private (0600 / 0700); every one gets ``0666 & ~umask`` (files) or
``0777 & ~umask`` (folders) before it is renamed into place, as ``open``/``mkdir`` would.
"""
from __future__ import annotations

import argparse
import contextlib
import ctypes
import errno
import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterable, Iterator

__all__ = [
    "NoSpaceError", "current_umask", "atomic_path", "write_bytes_atomic", "write_text_atomic",
    "write_json_atomic", "save_figure", "make_temp_dir", "check_output_folder", "OutputSet", "MANIFEST",
    "output_path", "refuse_broken_link", "file_record", "DATASET_FILE", "DatasetSchemaError", "read_dataset_meta", "inside", "read_manifest", "write_manifest", "written_here", "no_space", "cache_root",
    "Terminated", "request_termination", "request_interrupt", "pending_stop", "check_terminated",
    "termination_requested", "interrupt_requested", "clear_termination",
]


class Terminated(BaseException):
    """SIGTERM as an exception, so the clean-up of ``with`` blocks and ``finally`` runs."""


_TERMINATING = {"requested": False, "interrupted": False}


def request_termination() -> None:
    """The SIGTERM handler's body: remember the request, then raise :class:`Terminated`.

    The exception lands wherever the main thread is, and a library's bare ``except:``
    there (PyOpenGL has them) can swallow it; long loops call :func:`check_terminated`
    at their safe points, so a swallowed request still ends the work.
    """
    _TERMINATING["requested"] = True
    raise Terminated()


def request_interrupt() -> None:
    """The SIGINT handler's body: remember the request, then raise ``KeyboardInterrupt``
    (what Python's own handler raises), so that a Ctrl-C a library swallows or turns into
    its own error is still known as one (see :func:`pending_stop`)."""
    _TERMINATING["interrupted"] = True
    raise KeyboardInterrupt


def pending_stop() -> BaseException | None:
    """The exception of a SIGTERM (:class:`Terminated`) or Ctrl-C (``KeyboardInterrupt``)
    that was requested, else None: what an error caught after such a request really is."""
    if _TERMINATING["requested"]:
        return Terminated()
    if _TERMINATING["interrupted"]:
        return KeyboardInterrupt()
    return None


def check_terminated() -> None:
    """Raise the requested stop, if any (see :func:`request_termination`, :func:`request_interrupt`)."""
    stop = pending_stop()
    if stop is not None:
        raise stop


def termination_requested() -> bool:
    return bool(_TERMINATING["requested"])


def interrupt_requested() -> bool:
    return bool(_TERMINATING["interrupted"])


def clear_termination() -> None:
    _TERMINATING["requested"] = False
    _TERMINATING["interrupted"] = False


class NoSpaceError(OSError):
    """The disk (or quota) is full; the message names the file being written."""

    def __str__(self) -> str:
        return str(self.strerror)


def no_space(e: BaseException, path: str | Path) -> BaseException:
    """``e`` as a :class:`NoSpaceError` naming ``path`` if it is a full disk, else ``e``."""
    if isinstance(e, OSError) and not isinstance(e, NoSpaceError) and e.errno in (errno.ENOSPC, errno.EDQUOT):
        return NoSpaceError(e.errno, f"no space left on the device of {path} (writing it failed: {e.strerror})")
    return e


def current_umask() -> int:
    """The process's umask, read without changing it where Linux allows (no race with threads)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block succeeds.

    The temporary name keeps ``path``'s suffix (or ``suffix``) so that writers which pick a
    format from the extension (matplotlib, OpenCV) still do. On an exception it is removed;
    a full disk becomes :class:`NoSpaceError` naming ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=suffix or path.suffix or ".tmp", dir=path.parent)
    try:  # from the moment the file exists: a signal (SIGTERM -> exception) may come at any line
        os.close(fd)
        os.chmod(tmp, 0o666 & ~current_umask())
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException as e:
        Path(tmp).unlink(missing_ok=True)
        err = no_space(e, path)
        if err is not e:
            raise err from e
        raise


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
    return Path(path)


def write_text_atomic(path: str | Path, text: str) -> Path:
    return write_bytes_atomic(path, text.encode())


def write_json_atomic(path: str | Path, data: Any) -> Path:
    """JSON with sorted keys and a 2-space indent (stable bytes for the same data)."""
    return write_text_atomic(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def save_figure(fig: Any, path: str | Path, dpi: int = 100, close: bool = True, **savefig_kwargs: Any) -> Path:
    """Save a matplotlib figure as PNG atomically (and release it unless ``close=False``).

    ``savefig_kwargs`` go to :meth:`~matplotlib.figure.Figure.savefig` (e.g. ``bbox_inches``).
    """
    try:
        with atomic_path(path, ".png") as tmp:
            fig.savefig(tmp, dpi=dpi, format="png", **savefig_kwargs)
    finally:
        if close:
            import matplotlib.pyplot as plt

            plt.close(fig)
    return Path(path)


def make_temp_dir(parent: str | Path, prefix: str) -> Path:
    """A new uniquely named folder in ``parent`` with ``0777 & ~umask`` (not mkdtemp's 0700)."""
    tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    os.chmod(tmp, 0o777 & ~current_umask())
    return tmp


def cache_root() -> Path:
    """The cache folder: ``$PLACEMATCH_CACHE`` if set, else ``$XDG_CACHE_HOME/placematch``,
    else ``~/.cache/placematch`` (the XDG base directory rule: a relative
    ``XDG_CACHE_HOME`` is invalid and ignored)."""
    env = os.environ.get("PLACEMATCH_CACHE")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg and Path(xdg).is_absolute():
        return Path(xdg) / "placematch"
    return Path.home() / ".cache" / "placematch"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


#: in every output folder a command wrote: the names and contents of the files it wrote, so
#: that a later command replaces or removes only those (see :class:`OutputSet`)
MANIFEST = ".placematch-manifest.json"


def output_path(text: str) -> Path:
    """``argparse`` type of ``--out``: a path, never the empty string (which would be the
    working folder, written into without the user naming it)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path is not an output folder (it would be the working folder)")
    return Path(text)


#: the help of every command's ``--force`` (the rules are :func:`check_output_folder`'s)
FORCE_HELP = ("write into a non-empty --out that placematch did not write, replacing files of the output names "
              "(other files, and folders, are never touched)")


def add_force_argument(parser: argparse.ArgumentParser) -> None:
    """A command's ``--force``: the one exception to the output rules, worded once."""
    parser.add_argument("--force", action="store_true", help=FORCE_HELP)


def _plain_name(name: object) -> bool:
    return isinstance(name, str) and name not in ("", ".", "..", MANIFEST) and "/" not in name and "\0" not in name


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_record(path: Path) -> dict[str, Any]:
    """What a manifest records of a file a command wrote: its size and SHA-256."""
    return {"size": path.stat().st_size, "sha256": _sha256(path)}


def read_manifest(out: str | Path) -> dict[str, dict[str, Any]] | None:
    """``name -> {"size", "sha256"}`` of the files a command wrote in ``out``; None when
    ``out`` has no readable manifest. Entries that are not plain file names are ignored
    (a forged ``../x`` never makes a path outside ``out`` count as written)."""
    try:
        data = json.loads((Path(out) / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    files = data.get("files") if isinstance(data, dict) else None
    if not isinstance(files, dict):
        return None
    return {n: r for n, r in files.items() if _plain_name(n) and isinstance(r, dict)
            and isinstance(r.get("size"), int) and isinstance(r.get("sha256"), str)}


def written_here(out: Path, name: str, manifest: dict[str, dict[str, Any]] | None) -> bool:
    """Is ``out/name`` a file a command wrote, unchanged since (size and SHA-256 as recorded)?
    A folder counts when it holds a manifest of its own (an output set inside, e.g. one
    ``localise`` run)."""
    p = out / name
    if p.is_symlink():
        return False
    if p.is_dir():
        return manifest is not None and name in manifest and (p / MANIFEST).is_file()
    rec = (manifest or {}).get(name)
    if rec is None or not p.is_file():
        return False
    try:
        return rec.get("folder") is not True and p.stat().st_size == rec["size"] and _sha256(p) == rec["sha256"]
    except OSError:
        return False


def write_manifest(out: str | Path, files: dict[str, dict[str, Any]]) -> None:
    write_json_atomic(Path(out) / MANIFEST, {"files": files, "written_by": "placematch"})


def _refuse_input_overlap(out: Path, flag: str, inputs: Iterable[tuple[str, str | Path]]) -> None:
    ro = out.resolve()
    if ro == Path(ro.anchor):
        raise PermissionError(f"{flag} {out} is the root of the file system; choose a folder for the outputs")
    for iflag, path in inputs:
        if path is None:
            continue
        ri = Path(path).resolve()
        if ro == ri or ri in ro.parents:
            raise ValueError(
                f"{flag} {out} is {'the same folder as' if ro == ri else 'inside'} {iflag} {path}: outputs there "
                "would be read as inputs by the next run; choose a folder outside the inputs")


def refuse_broken_link(out: Path, flag: str) -> None:
    """A link to nothing (or a loop) as an output folder: refused, naming it, rather than
    replaced by the outputs or failing later with a bare Errno 40."""
    try:
        os.stat(out)
    except FileNotFoundError:
        if os.path.islink(out):
            raise NotADirectoryError(f"{flag} {out} is a symbolic link to a missing place ({os.readlink(out)})") from None
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise NotADirectoryError(f"{flag} {out} is a symbolic link loop") from None
        # anything else (a file on the way, no permission) is the checks' below to name


def check_output_folder(out: str | Path, flag: str = "output folder", known: Iterable[str] | None = None,
                        force: bool = False, inputs: Iterable[tuple[str, str | Path]] = ()) -> Path:
    """Check that ``out`` can become an output folder, creating nothing.

    ``out`` must be a folder or not exist; the nearest existing folder above it must be
    writable (a probe file is made and removed there). Raises ``NotADirectoryError`` /
    ``PermissionError`` naming ``flag`` and the path.

    With ``known`` (the names a command may write) the output rules apply too: ``out`` is
    not ``/`` nor equal to or inside one of ``inputs`` (``(flag, path)`` pairs); an
    existing non-empty ``out`` without a manifest (a folder no command wrote) is refused
    unless ``force``; a file of a ``known`` name that a command did not write (or that
    changed since) is refused unless ``force``; a folder of a ``known`` name that no
    command made is refused always (it is never removed).
    """
    out = Path(out)
    refuse_broken_link(out, flag)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{flag} {out} exists and is not a folder")
    if known is not None:
        _refuse_input_overlap(out, flag, inputs)
    parent = out.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise PermissionError(f"{flag} {out} is not a writable folder ({parent} is not a folder)")
    try:
        with tempfile.TemporaryFile(dir=parent):
            pass
        if out.is_dir():
            with tempfile.TemporaryFile(dir=out):
                pass
    except OSError as e:
        raise PermissionError(f"{flag} {out} is not a writable folder ({e.strerror or e})") from None
    if known is None or not out.is_dir():
        return out
    manifest = read_manifest(out)
    try:
        entries = sorted(p.name for p in out.iterdir() if p.name != MANIFEST)
    except OSError as e:
        raise PermissionError(f"{flag} {out} cannot be listed ({e.strerror or e})") from None
    if manifest is None and entries and not force:
        shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
        raise FileExistsError(
            f"{flag} {out} is a non-empty folder that placematch did not write ({shown}); choose a new or empty "
            "folder, or give --force to write beside those files")
    for name in sorted(set(known)):
        p = out / name
        if not (p.exists() or p.is_symlink()) or written_here(out, name, manifest):
            continue
        if p.is_dir() and not p.is_symlink():
            raise IsADirectoryError(f"{flag} {out}: {p} is a folder placematch did not make; not replacing it "
                                    "(move it, or choose another --out)")
        if not force:
            raise FileExistsError(f"{flag} {out}: {p} was not written by placematch (or was changed since); "
                                  "not replacing it: move it, or give --force")
    return out


# --------------------------------------------------------------------------- dataset.json

DATASET_FILE = "dataset.json"


class DatasetSchemaError(ValueError):
    """A ``dataset.json`` that does not follow :func:`read_dataset_meta`'s schema; the
    message names the file and the field."""


def _run_name_problem(name: object) -> str | None:
    if not isinstance(name, str):
        return f"is {type(name).__name__} {name!r:.40}, not a run name (a string)"
    if not name or name in (".", ".."):
        return f"{name!r} is not a run name"
    if "/" in name or "\\" in name or "\0" in name or os.path.isabs(name):
        return f"{name!r} is a path, not a folder name inside the dataset"
    if name.startswith("."):
        return f"{name!r} is hidden (a generation's temporary), not a run"
    try:
        name.encode("utf-8")
    except UnicodeEncodeError:
        return f"{name!r} is not valid UTF-8"
    return None


def read_dataset_meta(root: str | Path) -> dict[str, Any]:
    """``<root>/dataset.json``, checked against the one schema every reader uses.

    Required: an object with ``runs`` (a non-empty list of distinct run names, each a
    plain folder name inside ``root``: no ``/``, ``..``, absolute path or hidden name) and
    ``test`` (one of them). Optional, checked when present: ``synchronised`` (bool),
    ``seed`` (int), ``fps`` (finite number > 0), ``size`` ([width, height] positive ints),
    ``config`` and ``real`` (objects). Other fields are kept as they are. Raises
    :class:`DatasetSchemaError` naming the file and the field; never reads anything but
    that file.
    """
    f = Path(root) / DATASET_FILE
    try:
        text = f.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise DatasetSchemaError(f"{f} is not UTF-8 text ({e.reason} at byte {e.start})") from None
    except OSError as e:
        raise DatasetSchemaError(f"{f} cannot be read: {e.strerror or e}") from None
    try:
        # NaN / Infinity are not JSON: refused rather than carried into a configuration
        meta = json.loads(text, parse_constant=_no_constant)
    except (ValueError, RecursionError) as e:
        raise DatasetSchemaError(f"{f} is not valid JSON: {e}") from None
    if not isinstance(meta, dict):
        raise DatasetSchemaError(f"{f}: the top level must be an object with the fields 'runs' and 'test', got {type(meta).__name__}")
    runs = meta.get("runs")
    if not isinstance(runs, list) or not runs:
        got = "nothing" if "runs" not in meta else f"{json.dumps(runs)[:60]}"
        raise DatasetSchemaError(f"{f}: field 'runs' must be a non-empty list of run folder names, got {got}")
    seen: set[str] = set()
    for k, name in enumerate(runs):
        problem = _run_name_problem(name)
        if problem:
            raise DatasetSchemaError(f"{f}: field 'runs[{k}]' {problem}")
        if name in seen:
            raise DatasetSchemaError(f"{f}: field 'runs[{k}]' repeats run {name!r}")
        seen.add(name)
    test = meta.get("test")
    if not isinstance(test, str) or test not in seen:
        raise DatasetSchemaError(f"{f}: field 'test' must name one of the runs {runs}, got {test!r:.60}")
    checks = {
        "synchronised": (lambda v: isinstance(v, bool), "true or false"),
        "seed": (lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer"),
        "fps": (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and 0 < v < float("inf"),
                "a number > 0"),
        "size": (lambda v: isinstance(v, list) and len(v) == 2
                 and all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in v), "[width, height]"),
        "config": (lambda v: isinstance(v, dict), "an object"),
        "real": (lambda v: isinstance(v, dict), "an object"),
    }
    for field_name, (ok, what) in checks.items():
        if field_name in meta and not ok(meta[field_name]):
            raise DatasetSchemaError(f"{f}: field {field_name!r} must be {what}, got {json.dumps(meta[field_name])[:60]}")
    return meta


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON value")


def inside(root: str | Path, path: str | Path) -> bool:
    """Does ``path`` (links resolved) lie inside ``root``? A run folder that is a link out of
    its dataset is not read through it."""
    r, p = Path(root).resolve(), Path(path).resolve()
    return p == r or r in p.parents


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    AT_FDCWD, RENAME_EXCHANGE = -100, 2
    if renameat2(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), RENAME_EXCHANGE) == 0:
        return True
    return False


class OutputSet:
    """A folder of outputs that appears whole: written in a temporary sibling, renamed at the end.

    ``known`` names every file the command may write. The set carries a manifest
    (:data:`MANIFEST`: each file's size and SHA-256), and a later set replaces or removes
    only files that manifest proves were written by a command and are unchanged. On
    success the temporary folder replaces ``out`` in one rename (an atomic exchange on
    Linux) when ``out`` holds only such files; otherwise (a shared results folder, given
    ``--force``) each output is renamed in on its own and everything else is kept. The
    rules of :func:`check_output_folder` are checked on entering, before any work. On an
    exception nothing in ``out`` changes. Entering removes the temporaries of earlier runs
    whose process is gone (``kill -9``)::

        with OutputSet(out, ("matches.csv", "surface.png")) as tmp:
            write_text_atomic(tmp / "matches.csv", text)
    """

    def __init__(self, out: str | Path, known: Iterable[str], flag: str = "output folder", force: bool = False,
                 inputs: Iterable[tuple[str, str | Path]] = ()) -> None:
        self.out = Path(out)
        self.known = set(known)
        self.flag = flag
        self.force = force
        self.inputs = list(inputs)
        self.tmp: Path | None = None

    def _prefix(self, kind: str) -> str:
        return f".{self.out.name}.{kind}-{os.getpid()}-"

    def remove_stale(self) -> list[Path]:
        """Remove ``.<out>.tmp-<pid>-*`` / ``.<out>.old-<pid>-*`` siblings of dead processes."""
        removed = []
        parent = self.out.absolute().parent
        if not parent.is_dir():
            return removed
        for p in parent.glob(f".{self.out.name}.*-*-*"):
            kind, _, rest = p.name[len(self.out.name) + 2:].partition("-")
            pid = rest.split("-", 1)[0]
            if kind in ("tmp", "old") and pid.isdigit() and not _pid_alive(int(pid)):
                shutil.rmtree(p, ignore_errors=True)
                removed.append(p)
        return removed

    def __enter__(self) -> Path:
        check_output_folder(self.out, self.flag, self.known, self.force, self.inputs)
        if self.out.is_symlink():  # replace the folder it points to, not the link
            self.out = self.out.resolve()
        self.out.absolute().parent.mkdir(parents=True, exist_ok=True)
        self.remove_stale()
        self.tmp = make_temp_dir(self.out.absolute().parent, self._prefix("tmp"))
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> None:
        assert self.tmp is not None
        if exc_type is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            err = no_space(exc, getattr(exc, "filename", None) or self.out)
            if err is not exc:
                raise err from exc
            return
        try:
            self._commit()
        except BaseException as e:
            shutil.rmtree(self.tmp, ignore_errors=True)
            err = no_space(e, self.out)
            if err is not e:
                raise err from e
            raise

    def _commit(self) -> None:
        tmp, out = self.tmp, self.out
        written = sorted(p.name for p in tmp.iterdir() if p.name != MANIFEST)
        write_manifest(tmp, {n: file_record(tmp / n) for n in written if (tmp / n).is_file()})
        if not out.exists():
            os.rename(tmp, out)
            return
        previous = read_manifest(out)
        entries = [p.name for p in out.iterdir() if p.name != MANIFEST]
        if previous is not None and all((out / n).is_file() and written_here(out, n, previous) for n in entries):
            # every entry there is a file a command wrote, unchanged: the whole set is exchanged
            # in one step (a folder, even one with its own manifest, is never swapped away)
            if _exchange(tmp, out):
                shutil.rmtree(tmp, ignore_errors=True)  # now the previous set
                return
            old = Path(tempfile.mkdtemp(prefix=self._prefix("old"), dir=out.absolute().parent))
            os.rename(out, old / "set")
            os.rename(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
            return
        # checked again here, before anything is replaced: the folder may have changed during the work
        ours = {n for n in (*written, *(previous or {})) if written_here(out, n, previous)}
        for name in written:
            target = out / name
            if name in ours or not (target.exists() or target.is_symlink()):
                continue
            if target.is_dir() and not target.is_symlink():
                raise IsADirectoryError(f"{self.flag} {out}: {target} is a folder placematch did not make; not replacing it")
            if not self.force:
                raise FileExistsError(f"{self.flag} {out}: {target} appeared during the run; not replacing it")
        for name in written:
            os.replace(tmp / name, out / name)
        for name in sorted(set(previous or {}) - set(written)):
            if name in ours and (out / name).is_file():
                (out / name).unlink()  # an output of the previous set this one did not write
        os.replace(tmp / MANIFEST, out / MANIFEST)
        tmp.rmdir()
