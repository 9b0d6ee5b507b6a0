"""Image sequences: a folder of frames or a numpy stack, as one grayscale uint8 array.

Every method in `aligner` starts from an :class:`ImageSequence`; what it holds is a
``(n, H, W)`` uint8 stack (all frames resized to one size) and the frame names, so that
results can point back at files.
"""
from __future__ import annotations

import errno
import hashlib
import os
import re
import stat
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, TypeVar
from typing import Sequence as _Seq

import numpy as np

from . import lazy

cv2 = lazy.module("cv2")  # OpenCV's ~40 ms import only when a frame is decoded or described
tqdm = lazy.module("tqdm")  # ~50 ms, only when a folder is read

_T, _R = TypeVar("_T"), TypeVar("_R")

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")


class SequenceError(ValueError):
    """A sequence (folder, file or array) that cannot be used; the message names it."""


class SequenceWarning(UserWarning):
    """Input that is used but probably not what was meant (mixed frame sizes, one folder twice)."""


_JPEG, _PNG = b"\xff\xd8\xff", b"\x89PNG\r\n\x1a\n"


def _mismatch(path: Path, data: bytes) -> str | None:
    """Why a ``.jpg``/``.png`` file's bytes are not of its format (or are not whole), or None."""
    problem = _incomplete(data)
    if problem:
        return problem
    suffix = path.suffix.lower()
    if suffix in (".jpg", ".jpeg") and not data.startswith(_JPEG):
        return f"not a JPEG file (it starts with {data[:8]!r})"
    if suffix == ".png" and not data.startswith(_PNG):
        return f"not a PNG file (it starts with {data[:8]!r})"
    # the other formats' signatures: a bad file is named by the check before any work, not
    # by the decoder after the other folders were read
    for suffixes, ok, what in _SIGNATURES:
        if suffix in suffixes and not ok(data):
            return f"not a {what} file (it starts with {data[:8]!r})"
    return None


_SIGNATURES = (
    ((".webp",), lambda d: d[:4] == b"RIFF" and d[8:12] == b"WEBP", "WebP"),
    ((".bmp",), lambda d: d[:2] == b"BM", "BMP"),
    ((".tif", ".tiff"), lambda d: d[:4] in (b"II*\0", b"MM\0*", b"II+\0", b"MM\0+"), "TIFF"),
    ((".ppm", ".pgm"), lambda d: len(d) > 1 and d[:1] == b"P" and d[1:2] in b"123456", "PNM"),
)


def _incomplete(data: bytes) -> str | None:
    """Why the bytes of an image file cannot be a whole image, or None.

    Decoders accept a truncated file: libjpeg only warns "Premature end of JPEG file" and
    OpenCV returns the image with its missing part grey. A whole JPEG has an end-of-image
    marker after its last scan (0xFFD9 cannot occur inside entropy-coded data, which
    stuffs every 0xFF); a whole PNG has an IEND chunk.
    """
    if not data:
        return "empty (0 bytes)"
    if data.startswith(_JPEG):
        # no end-of-image marker, or a scan (0xFFDA) starting after the last one; searched
        # forward from that marker, not backward over the whole image data for the last scan
        eoi = data.rfind(b"\xff\xd9")
        if eoi < 2 or data.find(b"\xff\xda", eoi) >= 0:
            return f"truncated ({len(data)} bytes, no JPEG end-of-image marker after its image data)"
        return _jpeg_damage(data)
    elif data.startswith(_PNG):
        if data.rfind(b"IEND") < 0:
            return f"truncated ({len(data)} bytes, no PNG IEND chunk)"
    return None


def _jpeg_damage(data: bytes) -> str | None:
    """Why a JPEG's entropy-coded data is not whole (cut short, an end marker appended), or None.

    The markers cannot tell: the scan's length is known only by decoding it. libjpeg-turbo
    decodes it at 1/8 scale in ``strict`` mode (simplejpeg), which turns libjpeg's "Corrupt
    JPEG data: premature end of data segment" warning, ignored by OpenCV and Pillow, into an
    error: about 1 ms for a 960x540 frame (every scan's Huffman data is read; the IDCT of
    1/8 of the pixels is what the scale saves)."""
    import simplejpeg

    try:
        simplejpeg.decode_jpeg(data, strict=True, colorspace="GRAY", min_height=1, min_width=1)
    except ValueError as e:
        # damage only: a JPEG libjpeg-turbo cannot read for another reason (an unusual
        # colour space, lossless coding) is left to OpenCV, which may read it
        if "corrupt" in str(e).lower() or "premature" in str(e).lower():
            return f"damaged JPEG data ({e})"
    except Exception:  # noqa: BLE001 - see above
        return None
    return None


#: the most pixels one frame may have: 50 Mpixel (an 8660x5773 photo). A 30000x30000 PNG is
#: 8 MB on disk and 2.7 GB decoded; its header says so, and it is refused before decoding.
#: ``$PLACEMATCH_MAX_PIXELS`` overrides it.
MAX_PIXELS = 50_000_000
#: bytes on disk per allowed pixel: 8 covers uncompressed 16-bit RGBA (TIFF, PPM); a larger
#: file cannot be a frame within the pixel bound, and is refused before it is read
FILE_BYTES_PER_PIXEL = 8
PIXELS_ENV = "PLACEMATCH_MAX_PIXELS"


def max_pixels() -> int:
    """The pixel bound per frame: ``$PLACEMATCH_MAX_PIXELS`` (e.g. ``200M``, ``1e8``) or :data:`MAX_PIXELS`."""
    env = os.environ.get(PIXELS_ENV)
    if not env:
        return MAX_PIXELS
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][0-9]+)?)\s*([kKmMgG]?)\s*", env)
    value = float(m.group(1)) * {"": 1, "k": 1e3, "m": 1e6, "g": 1e9}[m.group(2).lower()] if m else 0
    if not value >= 1 or value > 1e12:
        raise SequenceError(f"{PIXELS_ENV}={env!r} is not a number of pixels such as 50M or 2e8")
    return int(value)


def _human(n: float) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{int(n)} bytes"


def _kind(mode: int) -> str:
    return next((k for test, k in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                                   (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"),
                                   (stat.S_ISDIR, "a folder")) if test(mode)), "not a regular file")


def _read_frame_file(path: Path, bound: int | None = None) -> bytes:
    """A frame file's bytes, after proving it a regular file of a size a frame can have.

    Opened without blocking (a FIFO has no writer) and checked on the open file (fstat),
    so it cannot be swapped for a device between the check and the read; read to at most
    its size then, so a file growing meanwhile is refused rather than read on.
    """
    bound = max_pixels() if bound is None else bound
    limit = bound * FILE_BYTES_PER_PIXEL + (1 << 20)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        why = "it is a symbolic link loop" if e.errno == errno.ELOOP else (e.strerror or str(e))
        raise SequenceError(f"image file {path} cannot be read: {why}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise SequenceError(f"image file {path} is {_kind(st.st_mode)}, not a regular file: frames must be files")
        if st.st_size > limit:
            raise SequenceError(
                f"image file {path} is {_human(st.st_size)} on disk, more than a frame of at most {bound:,} "
                f"pixels takes ({_human(limit)}); refused before reading it (raise {PIXELS_ENV} for larger frames)")
        os.set_blocking(fd, True)
        with os.fdopen(fd, "rb", closefd=True) as f:
            fd = -1
            data = f.read(st.st_size + 1)  # read(n) allocates n: the size on disk, not the bound
    except OSError as e:
        raise SequenceError(f"image file {path} cannot be read: {e.strerror or e}") from None
    finally:
        if fd >= 0:
            os.close(fd)
    if len(data) > st.st_size:
        raise SequenceError(f"image file {path} grew while being read (is something writing it?)")
    return data


def _pil_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from the header by Pillow (lazy: nothing is decoded), for the formats
    :func:`header_size` does not parse; None if Pillow cannot tell."""
    import io

    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - matplotlib brings Pillow
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # DecompressionBombWarning: the bound below decides
            with Image.open(io.BytesIO(data)) as im:
                return int(im.size[0]), int(im.size[1])
    except Image.DecompressionBombError as e:
        m = re.search(r"\((\d+) pixels", str(e))
        return (int(m.group(1)), 1) if m else (2**31, 1)
    except Exception:  # noqa: BLE001 - any header Pillow cannot read: the decoder then judges the file
        return None


def _bmp_size(data: bytes) -> tuple[int, int] | None:
    """A BMP's (width, |height|) from its BITMAPINFOHEADER (or later), for the pixel bound
    only (Pillow's lazy open costs ~3 ms a frame; a negative height is a top-down bitmap)."""
    if data[:2] != b"BM" or len(data) < 26 or int.from_bytes(data[14:18], "little") < 40:
        return None
    return (int.from_bytes(data[18:22], "little", signed=True), abs(int.from_bytes(data[22:26], "little", signed=True)))


def check_pixels(path: Path, data: bytes, bound: int | None = None) -> tuple[int, int] | None:
    """The frame's (width, height) from its header, refused (naming the file) above
    :func:`max_pixels`: before the decoder allocates what the header claims."""
    wh = _header_dims(data, exif_ok=True) or _bmp_size(data) or _pil_size(data)
    if wh is not None:
        pixels, bound = wh[0] * wh[1], max_pixels() if bound is None else bound
        if wh[0] <= 0 or wh[1] <= 0:
            raise SequenceError(f"image file {path} cannot be read as an image: its header says {wh[0]}x{wh[1]}")
        if pixels > bound:
            shown = f"{wh[0]}x{wh[1]}" if wh[1] > 1 else f"{pixels:,} pixels"
            raise SequenceError(
                f"image file {path} is {shown} ({pixels / 1e6:.0f} Mpixel) by its header: more than the "
                f"{bound / 1e6:g} Mpixel a frame may have (decoded it would take {_human(pixels * 3)}); "
                f"set {PIXELS_ENV} to allow it")
    return wh


#: bytes read for a header alone: JPEG's size comes after its EXIF/ICC segments (<64 kB each)
HEAD_BYTES = 256 * 1024


def header_dims(folder: str | Path) -> tuple[int, int] | None:
    """(width, height) of a folder's frame (the first by name, :func:`count_images`) from the
    head of its file alone (nothing decoded, the file not read whole), or None when its
    header does not tell."""
    return file_header_dims(count_images(folder)[1])


def _whole_bytes(path: Path, bound: int | None = None) -> bytes:
    """The bytes of an image file, or a SequenceError naming it (not a regular file, too
    large on disk or by its header, unreadable, empty, truncated, or not of the format its
    ``.jpg``/``.png`` suffix says)."""
    data = _read_frame_file(path, bound)
    problem = _mismatch(path, data)
    if problem:
        raise SequenceError(f"image file {path} cannot be read as an image: it is {problem}")
    check_pixels(path, data, bound)
    return data


def read_image(path: str | Path, colour: bool = False) -> np.ndarray:
    """One image file as gray ``(H, W)`` (or BGR ``(H, W, 3)``) uint8.

    Raises:
        SequenceError: naming the file when it cannot be read, is truncated or empty, is
            not of its suffix's format, or does not decode.
    """
    return _decode(Path(path), _whole_bytes(Path(path)), colour)


def _decode(path: Path, data: bytes, colour: bool = False) -> np.ndarray:
    try:
        im = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR if colour else cv2.IMREAD_GRAYSCALE)
    except cv2.error as e:  # e.g. a header OpenCV refuses (its own size limit): named, not a traceback
        msg = str(e).strip().splitlines()[-1] if str(e).strip() else "decoder error"
        raise SequenceError(f"image file {path} cannot be read as an image ({msg})") from None
    except MemoryError:
        raise SequenceError(f"image file {path} cannot be read as an image: decoding it needs more memory than "
                            "there is (see PLACEMATCH_MAX_PIXELS)") from None
    if im is None:
        raise SequenceError(f"image file {path} cannot be read as an image")
    return im


#: files per thread task when reading and hashing: a file is ~0.1 ms of work, and a task
#: per file made two threads slower than one (Gardens Point: 40 vs 22 ms a folder)
HASH_CHUNK = 32


def check_images(folder: Path, threads: int | None = None) -> list[Path]:
    """:func:`list_images`, and every file readable and whole (bytes checked, nothing
    decoded), so a bad frame is named before any work rather than after minutes of it.
    Files are read on ``threads`` threads (default :func:`frame_threads`): reading releases the GIL."""
    paths = list_images(folder)
    for _ in map_in_threads(_whole_bytes, paths, frame_threads(threads), HASH_CHUNK):
        pass
    return paths


def file_digest(data: bytes) -> bytes:
    """The SHA-256 of one frame file's bytes (hashlib releases the GIL: threads hash in parallel)."""
    return hashlib.sha256(data).digest()


def frames_digest(paths: _Seq[Path], file_digests: _Seq[bytes]) -> str:
    """One hex digest of a sequence's content: every frame's name and bytes, in order.

    Names count (a renamed frame reorders the sequence); folders do not (a copied dataset
    has the same content)."""
    h = hashlib.sha256(b"placematch-frames-1\0")
    for p, d in zip(paths, file_digests, strict=True):
        h.update(Path(p).name.encode("utf-8", "surrogateescape") + b"\0" + d)
    return h.hexdigest()


def file_digests(paths: _Seq[Path], threads: int | None = None) -> list[bytes]:
    """Every file checked as :func:`check_images` checks it and its :func:`file_digest`, from
    one read per file, on ``threads`` threads."""
    return list(map_in_threads(lambda p: file_digest(_whole_bytes(p)), paths, frame_threads(threads), HASH_CHUNK))


def hash_images(folder: Path, threads: int | None = None) -> tuple[list[Path], str]:
    """:func:`check_images` and :func:`frames_digest` of the bytes it read (one read per file)."""
    paths = list_images(folder)
    return paths, frames_digest(paths, file_digests(paths, threads))


def warn_same_folders(test: Path, refs: _Seq[Path]) -> None:
    """A :class:`SequenceWarning` for a reference that is the test folder or another reference."""
    seen: list[tuple[str, Path]] = [("--test", Path(test))]
    for r in refs:
        for flag, other in seen:
            try:
                same = os.path.samefile(r, other)
            except OSError:
                same = False
            if same:
                what = "every test frame will match itself" if flag == "--test" else "it is used twice"
                warnings.warn(f"--ref {r} is the same folder as {flag} {other}: {what}", SequenceWarning, stacklevel=2)
        seen.append(("--ref", Path(r)))


def natural_key(name: str) -> list:
    """Sort key so that ``img2`` comes before ``img10``."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


@dataclass(frozen=True)
class ImageSequence:
    """A sequence of grayscale frames of one size.

    Attributes:
        images: ``(n, H, W)`` uint8.
        names: one name per frame (file name, or ``frame_000123`` for arrays).
        source: where it came from (a folder, or ``"<array>"``).
    """

    images: np.ndarray
    names: tuple[str, ...] = field(default=())
    source: str = "<array>"

    def __post_init__(self) -> None:
        if self.images.ndim != 3 or self.images.dtype != np.uint8:
            raise SequenceError(
                f"sequence {self.source}: images must be a (n, H, W) uint8 array, "
                f"got shape {self.images.shape} dtype {self.images.dtype}"
            )
        if len(self.images) == 0:
            raise SequenceError(f"sequence {self.source} is empty")
        if not self.names:
            object.__setattr__(self, "names", tuple(f"frame_{i:06d}" for i in range(len(self.images))))
        if len(self.names) != len(self.images):
            raise SequenceError(
                f"sequence {self.source}: {len(self.names)} names for {len(self.images)} frames"
            )

    def __len__(self) -> int:
        return len(self.images)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of every frame."""
        return int(self.images.shape[2]), int(self.images.shape[1])


def parse_size(text: str) -> tuple[int, int]:
    """Parse ``"320x240"`` into ``(320, 240)``; a clear error otherwise."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(text))
    if not m or int(m.group(1)) <= 0 or int(m.group(2)) <= 0:
        raise SequenceError(f"size {text!r} is not WIDTHxHEIGHT with positive integers (e.g. 320x240)")
    return int(m.group(1)), int(m.group(2))


#: frames wider than this are shrunk to it (aspect kept) when no size is given
WORKING_WIDTH = 320


def working_size(
    native_w: int, native_h: int, size: tuple[int, int] | None = None, max_width: int = WORKING_WIDTH
) -> tuple[int, int]:
    """The frame size every method works at: ``size`` when asked for, else the native size
    shrunk to ``max_width`` (aspect kept) -- never enlarged: upsampling a 64x32 frame adds
    no information and costs accuracy, time and memory.
    """
    if size is not None:
        _check_size(size)
        return int(size[0]), int(size[1])
    if native_w <= 0 or native_h <= 0:
        raise SequenceError(f"native frame size {native_w}x{native_h} is not positive")
    if native_w <= max_width:
        return int(native_w), int(native_h)
    return int(max_width), max(1, int(round(max_width * native_h / native_w)))


def _check_size(size: tuple[int, int] | None) -> None:
    if size is None:
        return
    if len(size) != 2 or any((not isinstance(v, (int, np.integer))) or v <= 0 for v in size):
        raise SequenceError(f"size {size!r} must be (width, height) with positive integers")


def to_gray(image: np.ndarray) -> np.ndarray:
    """RGB/RGBA/gray array -> gray uint8 (OpenCV's luma weights)."""
    if image.ndim == 2:
        gray = image
    elif image.ndim == 3 and image.shape[2] in (3, 4):
        gray = cv2.cvtColor(np.ascontiguousarray(image[..., :3]), cv2.COLOR_RGB2GRAY)
    else:
        raise SequenceError(f"an image must be (H, W) or (H, W, 3|4), got shape {image.shape}")
    if gray.dtype != np.uint8:
        if np.issubdtype(gray.dtype, np.floating) and gray.size and np.nanmax(gray) <= 1.0:
            gray = gray * 255.0
        gray = np.clip(np.nan_to_num(gray), 0, 255).astype(np.uint8)
    return gray


def resize(gray: np.ndarray, size: tuple[int, int] | None) -> np.ndarray:
    """Resize to (width, height) with area interpolation (right for shrinking)."""
    if size is None or (gray.shape[1], gray.shape[0]) == tuple(size):
        return gray
    return cv2.resize(gray, tuple(int(v) for v in size), interpolation=cv2.INTER_AREA)


def _entry_is_file(entry: os.DirEntry) -> bool:
    try:
        return entry.is_file()
    except OSError:  # a link loop: not a file; named below if it is named like a frame
        return False


def list_images(folder: Path) -> list[Path]:
    """Image files of a folder in natural order; errors name the folder."""
    folder = Path(folder)
    try:
        st = os.stat(folder)
    except FileNotFoundError:
        link = " (a symbolic link to a missing place)" if os.path.islink(folder) else ""
        raise SequenceError(f"sequence folder {folder} does not exist{link}") from None
    except OSError as e:
        why = "is a symbolic link loop" if e.errno == errno.ELOOP else f"cannot be read: {e.strerror or e}"
        raise SequenceError(f"sequence folder {folder} {why}") from None
    if not stat.S_ISDIR(st.st_mode):
        raise SequenceError(f"sequence folder {folder} is not a folder")
    # scandir: the entry's type comes with the listing (no stat per file); one command lists
    # each folder several times (checks, sizes, memory estimate, loading)
    try:
        with os.scandir(folder) as entries:
            listed = [(e.name, _entry_is_file(e)) for e in entries if not e.name.startswith(".")]
    except OSError as e:
        raise SequenceError(f"sequence folder {folder} cannot be listed: {e.strerror or e}") from None
    files = [n for n, is_file in listed if is_file]
    for name, is_file in listed:
        if os.path.splitext(name)[1].lower() not in IMAGE_SUFFIXES:
            continue
        try:
            name.encode("utf-8")
        except UnicodeEncodeError:
            # refused here, not after the work when the results are written as UTF-8
            raise SequenceError(f"sequence folder {folder}: the file name {os.fsencode(name)!r} is not valid UTF-8; "
                                "rename it") from None
        if not is_file:
            # a FIFO, a device (/dev/zero), a dangling link or a link loop named like a frame:
            # refused, not skipped (a frame missing from the sequence shifts every index after it)
            _read_frame_file(folder / name)
            raise SequenceError(f"image file {folder / name} is not a regular file")  # pragma: no cover
    images = sorted((n for n in files if os.path.splitext(n)[1].lower() in IMAGE_SUFFIXES), key=natural_key)
    if not images:
        others = f" (it holds {len(files)} other files, e.g. {min(files, key=natural_key)})" if files else ""
        raise SequenceError(f"sequence folder {folder} holds no images{others}")
    return [folder / n for n in images]


def count_images(folder: str | Path) -> tuple[int, Path]:
    """How many image files a folder holds, and one of them (the first by name), from its
    listing alone: no file is opened, and the names are not sorted (natural order costs
    ~2 s per 10^5 names; counting, 0.1 s), so what cannot fit is refused in seconds.

    Raises:
        SequenceError: as :func:`list_images` (missing, not a folder, unlistable, no images).
    """
    folder = Path(folder)
    try:
        # names only (the types and the other checks are list_images', before the frames are read)
        names = [n for n in os.listdir(folder) if n.lower().endswith(IMAGE_SUFFIXES) and not n.startswith(".")]
    except OSError:
        list_images(folder)  # names what is wrong
        raise
    if not names:
        list_images(folder)  # raises: no images (naming what the folder holds)
    return len(names), folder / min(names)


def file_header_dims(path: str | Path) -> tuple[int, int] | None:
    """(width, height) of one image file from its head alone (nothing decoded), or None."""
    try:
        with open(path, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
                return None
            head = f.read(HEAD_BYTES)
    except OSError:
        return None
    return header_size(head) or _pil_size(head)


#: JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic): they hold the size
_JPEG_SOF = frozenset((0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF))


def header_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) of a JPEG or PNG from its header, without decoding (nor importing
    OpenCV); None when the header does not settle it: another format, or EXIF data (an
    orientation tag would make the decoded frame's size the header's turned by 90°)."""
    return _header_dims(data, exif_ok=False)


def _header_dims(data: bytes, exif_ok: bool) -> tuple[int, int] | None:
    """:func:`header_size`; with ``exif_ok`` the stored (width, height) even beside EXIF
    data (an orientation turns the frame, not its pixel count: enough for the pixel bound)."""
    if data.startswith(_PNG):
        idat = data.find(b"IDAT")
        if len(data) < 24 or data[12:16] != b"IHDR" or (
                not exif_ok and b"eXIf" in data[: idat if idat >= 0 else len(data)]):
            return None
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if not data.startswith(_JPEG):
        return None
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte before a marker
            i += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:  # markers without a length
            i += 2
            continue
        length = int.from_bytes(data[i + 2 : i + 4], "big")
        if marker == 0xE1 and data[i + 4 : i + 8] == b"Exif" and not exif_ok:
            return None
        if marker in _JPEG_SOF:
            if i + 9 > len(data):
                return None
            return int.from_bytes(data[i + 7 : i + 9], "big"), int.from_bytes(data[i + 5 : i + 7], "big")
        if marker in (0xD9, 0xDA) or length < 2:  # image data before any frame header: not ours to read
            return None
        i += 2 + length
    return None


def image_size(source: str | Path | np.ndarray | ImageSequence) -> tuple[int, int]:
    """(width, height) of a sequence's first frame, reading one file at most."""
    if isinstance(source, ImageSequence):
        return source.size
    if isinstance(source, (str, Path)):
        first = list_images(Path(source))[0]
        data = _whole_bytes(first)
        size = header_size(data)
        if size is None:
            im = _decode(first, data)
            size = int(im.shape[1]), int(im.shape[0])
        return size
    arr = np.asarray(source[0])
    if arr.ndim not in (2, 3) or arr.size == 0:
        raise SequenceError(f"sequence <array>: frame 0 has shape {arr.shape}, not an image")
    return int(arr.shape[1]), int(arr.shape[0])


class MixedSizes:
    """Notes frames whose size differs from the first frame's, and warns once per sequence:
    resizing them to one size stretches any whose aspect differs."""

    def __init__(self, folder: Path) -> None:
        self.folder, self.first, self.odd, self.count = folder, None, None, 0

    def add(self, path: Path, wh: tuple[int, int]) -> None:
        """Note one frame's native ``(width, height)``."""
        wh = (int(wh[0]), int(wh[1]))
        if self.first is None:
            self.first = (path, wh)
        elif wh != self.first[1]:
            self.count += 1
            self.odd = self.odd or (path, wh)

    def warn(self, target: tuple[int, int]) -> None:
        if self.count:
            (p0, s0), (p1, s1) = self.first, self.odd
            warnings.warn(
                f"sequence folder {self.folder}: frames of mixed sizes ({self.count} differ from {p0.name}'s "
                f"{s0[0]}x{s0[1]}, e.g. {p1.name} is {s1[0]}x{s1[1]}); all are resized to {target[0]}x{target[1]}",
                SequenceWarning, stacklevel=3)


#: most threads for work frame by frame (decoding, describing): a frame is a few ms of work,
#: more threads than this only add start-up and memory traffic
MAX_FRAME_THREADS = 8


def frame_threads(threads: int | None = None) -> int:
    """Threads for work frame by frame: ``threads`` when given, else one per core this
    process may run on (its CPU affinity, not the machine's count), at most :data:`MAX_FRAME_THREADS`."""
    if threads is not None:
        if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
            raise SequenceError(f"threads must be a positive integer, got {threads!r}")
        return int(threads)
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(cores, MAX_FRAME_THREADS))


def map_in_threads(fn: Callable[[_T], _R], items: _Seq[_T], threads: int, chunk: int = 1) -> Iterator[_R]:
    """``fn`` over ``items`` on ``threads`` threads; the results in order, each once it is ready.

    For work that releases the GIL (OpenCV, most of numpy) on independent items, so the
    results do not depend on the thread count. The first failing item in order raises (the
    error a serial loop would give); items not yet started are cancelled rather than
    worked on for nothing. ``chunk``: items per task, for items of a few tens of µs
    (hashing a file), where a task each would cost more in hand-offs than the work.
    """
    if threads <= 1 or len(items) <= chunk:
        yield from map(fn, items)
        return
    pool = ThreadPoolExecutor(min(threads, -(-len(items) // chunk)), thread_name_prefix="placematch")
    try:
        if chunk <= 1:
            yield from pool.map(fn, items)
        else:
            for part in pool.map(lambda s: [fn(x) for x in items[s : s + chunk]], range(0, len(items), chunk)):
                yield from part
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


#: most frames per decoding task (fewer when a run has too few for a few tasks per thread)
FRAME_CHUNK = 32


def read_frames(
    paths: _Seq[Path],
    size: tuple[int, int] | None = None,
    rgb: bool = False,
    threads: int | None = None,
    desc: str | None = None,
    on_bytes: Callable[[int, bytes], None] | None = None,
) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Decode image files into one stack, every frame resized to ``size``, in parallel threads.

    ``cv2.imdecode`` and ``cv2.resize`` release the GIL, so threads decode frames at the
    same time (two threads: 1.87x on two idle cores, issue 16); each frame is decoded and
    resized on its own, so the stack is byte for byte the one a serial loop gives,
    whatever the thread count.

    Args:
        paths: the files, in the order of the stack.
        size: ``(width, height)`` of every frame; ``None``: the first frame's size.
        rgb: ``(n, H, W, 3)`` RGB instead of ``(n, H, W)`` grey.
        threads: decoding threads (default :func:`frame_threads`; 1 decodes serially).
        desc: a tqdm bar with this label (shown on a terminal only); ``None``: no bar.
        on_bytes: called (on the decoding thread) with every file's index and the very
            bytes decoded, e.g. to hash the content the stack was made of.

    Returns:
        ``(stack, native)``: the uint8 stack and every file's own ``(width, height)``.

    Raises:
        SequenceError: naming the first file in order that cannot be read or decoded.
    """
    _check_size(size)
    threads = frame_threads(threads)
    paths = [Path(p) for p in paths]
    if not paths:
        raise SequenceError("no image files to read")
    bound = max_pixels()  # once, not twice per frame (its environment lookup was 10 % of a 64x32 frame)

    def read(i: int) -> np.ndarray:
        data = _whole_bytes(paths[i], bound)
        if on_bytes is not None:
            on_bytes(i, data)
        return _decode(paths[i], data, rgb)

    first = read(0)
    target = tuple(size) if size is not None else (first.shape[1], first.shape[0])
    out = np.empty((len(paths), target[1], target[0], *((3,) if rgb else ())), dtype=np.uint8)
    native: list[tuple[int, int]] = [(0, 0)] * len(paths)

    def work(i: int) -> None:
        im = first if i == 0 else read(i)
        native[i] = (int(im.shape[1]), int(im.shape[0]))
        im = resize(im, target)
        out[i] = cv2.cvtColor(im, cv2.COLOR_BGR2RGB) if rgb else im

    # frames by chunks, a few per thread: a 64x32 PNG is ~0.3 ms of work, and a task per
    # frame made two threads slower than a plain loop (issue 27: 1.10 vs 0.58 s)
    chunk = max(1, min(FRAME_CHUNK, len(paths) // (4 * threads)))
    bar = tqdm.tqdm(total=len(paths), desc=desc, unit="frame", leave=False, disable=None if desc else True)
    with bar:
        for _ in map_in_threads(work, range(len(paths)), threads, chunk):
            bar.update()
    return out, native


def load_sequence(
    source: str | Path | np.ndarray | ImageSequence | _Seq[np.ndarray],
    size: tuple[int, int] | None = None,
    progress: bool = False,
    threads: int | None = None,
    on_bytes: Callable[[int, bytes], None] | None = None,
) -> ImageSequence:
    """Load a sequence from a folder of images or an array stack.

    Args:
        source: a folder (natural sort of its image files), an ``(n, H, W[, 3])`` array,
            a list of images, or an :class:`ImageSequence` (resized if ``size`` differs).
        size: ``(width, height)`` every frame is resized to; ``None`` keeps the first
            frame's size (later frames of another size are resized to it).
        progress: a tqdm bar while reading a folder (shown on a terminal only).
        threads: threads decoding a folder's frames (default: one per core, at most
            :data:`MAX_FRAME_THREADS`; 1: serial); the stack is the same for any count.
        on_bytes: a folder's every file index and bytes, as decoded (see :func:`read_frames`).

    Raises:
        SequenceError: empty folder or array, a file that is not a readable image (named).
    """
    _check_size(size)
    if isinstance(source, ImageSequence):
        if size is None or source.size == tuple(size):
            return source
        imgs = np.stack([resize(im, size) for im in source.images])
        return ImageSequence(imgs, source.names, source.source)
    if isinstance(source, (str, Path)):
        folder = Path(source)
        paths = list_images(folder)
        images, native = read_frames(paths, size, threads=threads, desc=f"loading {folder.name}" if progress else None,
                                     on_bytes=on_bytes)
        sizes = MixedSizes(folder)
        for p, wh in zip(paths, native):
            sizes.add(p, wh)
        sizes.warn((images.shape[2], images.shape[1]))
        return ImageSequence(images, tuple(p.name for p in paths), str(folder))
    arr_list = list(source) if not isinstance(source, np.ndarray) else source
    if len(arr_list) == 0:
        raise SequenceError("sequence <array> is empty")
    frames = []
    target = size
    for i, im in enumerate(arr_list):
        im = np.asarray(im)
        if im.size == 0:
            raise SequenceError(f"sequence <array>: frame {i} is empty")
        g = to_gray(im)
        if target is None:
            target = (g.shape[1], g.shape[0])
        frames.append(resize(g, target))
    return ImageSequence(np.stack(frames))
