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
- :func:`check_output_folder`: is an output folder usable, without creating anything;
- :func:`cache_root`: the one cache folder (generated scenarios, described frames);
- a full disk is reported as :class:`NoSpaceError` ("no space left on the device of X").

Temporary files come from :func:`tempfile.mkstemp` / :func:`~tempfile.mkdtemp`, which
make them private (0600 / 0700); every one gets ``0666 & ~umask`` (files) or
``0777 & ~umask`` (folders) before it is renamed into place, as ``open``/``mkdir`` would.
"""
from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterable, Iterator

__all__ = [
    "NoSpaceError", "current_umask", "atomic_path", "write_bytes_atomic", "write_text_atomic",
    "write_json_atomic", "save_figure", "make_temp_dir", "check_output_folder", "OutputSet", "no_space", "cache_root",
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


def check_output_folder(out: str | Path, flag: str = "output folder") -> Path:
    """Check that ``out`` can become an output folder, creating nothing.

    ``out`` must be a folder or not exist; the nearest existing folder above it must be
    writable (a probe file is made and removed there). Raises ``NotADirectoryError`` /
    ``PermissionError`` naming ``flag`` and the path.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{flag} {out} exists and is not a folder")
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
    return out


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

    ``known`` names every file the command may write. On success the temporary folder
    replaces ``out`` in one rename (an atomic exchange on Linux) when ``out`` holds only
    such files; when it also holds other files (a shared results folder), those are kept
    and each output is renamed in on its own, and outputs of the previous set that this
    one did not write are removed. On an exception nothing in ``out`` changes. Entering
    removes the temporaries of earlier runs whose process is gone (``kill -9``)::

        with OutputSet(out, ("matches.csv", "surface.png")) as tmp:
            write_text_atomic(tmp / "matches.csv", text)
    """

    def __init__(self, out: str | Path, known: Iterable[str], flag: str = "output folder") -> None:
        self.out = Path(out)
        self.known = set(known)
        self.flag = flag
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
        check_output_folder(self.out, self.flag)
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
        if not out.exists():
            os.rename(tmp, out)
            return
        foreign = [p for p in out.iterdir() if p.name not in self.known]
        if not foreign:
            if _exchange(tmp, out):
                shutil.rmtree(tmp, ignore_errors=True)  # now the previous set
                return
            old = Path(tempfile.mkdtemp(prefix=self._prefix("old"), dir=out.absolute().parent))
            os.rename(out, old / "set")
            os.rename(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
            return
        written = {p.name for p in tmp.iterdir()}
        for name in sorted(written):
            os.replace(tmp / name, out / name)
        for name in self.known - written:
            stale = out / name
            if stale.is_dir() and not stale.is_symlink():
                shutil.rmtree(stale)
            else:
                stale.unlink(missing_ok=True)
        tmp.rmdir()
