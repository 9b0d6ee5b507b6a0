"""Image sequences: a folder of frames or a numpy stack, as one grayscale uint8 array.

Every method in `aligner` starts from an :class:`ImageSequence`; what it holds is a
``(n, H, W)`` uint8 stack (all frames resized to one size) and the frame names, so that
results can point back at files.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence as _Seq

import cv2
import numpy as np
from tqdm import tqdm

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")


class SequenceError(ValueError):
    """A sequence (folder, file or array) that cannot be used; the message names it."""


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


def list_images(folder: Path) -> list[Path]:
    """Image files of a folder in natural order; errors name the folder."""
    folder = Path(folder)
    if not folder.exists():
        raise SequenceError(f"sequence folder {folder} does not exist")
    if not folder.is_dir():
        raise SequenceError(f"sequence folder {folder} is not a folder")
    files = sorted(
        (p for p in folder.iterdir() if p.is_file() and not p.name.startswith(".")),
        key=lambda p: natural_key(p.name),
    )
    images = [p for p in files if p.suffix.lower() in IMAGE_SUFFIXES]
    if not images:
        others = f" (it holds {len(files)} other files, e.g. {files[0].name})" if files else ""
        raise SequenceError(f"sequence folder {folder} holds no images{others}")
    return images


def image_size(source: str | Path | np.ndarray | ImageSequence) -> tuple[int, int]:
    """(width, height) of a sequence's first frame, reading one file at most."""
    if isinstance(source, ImageSequence):
        return source.size
    if isinstance(source, (str, Path)):
        first = list_images(Path(source))[0]
        im = cv2.imread(str(first), cv2.IMREAD_GRAYSCALE)
        if im is None:
            raise SequenceError(f"image file {first} cannot be read as an image")
        return int(im.shape[1]), int(im.shape[0])
    arr = np.asarray(source[0])
    if arr.ndim not in (2, 3) or arr.size == 0:
        raise SequenceError(f"sequence <array>: frame 0 has shape {arr.shape}, not an image")
    return int(arr.shape[1]), int(arr.shape[0])


def load_sequence(
    source: str | Path | np.ndarray | ImageSequence | _Seq[np.ndarray],
    size: tuple[int, int] | None = None,
    progress: bool = False,
) -> ImageSequence:
    """Load a sequence from a folder of images or an array stack.

    Args:
        source: a folder (natural sort of its image files), an ``(n, H, W[, 3])`` array,
            a list of images, or an :class:`ImageSequence` (resized if ``size`` differs).
        size: ``(width, height)`` every frame is resized to; ``None`` keeps the first
            frame's size (later frames of another size are resized to it).
        progress: a tqdm bar while reading a folder (shown on a terminal only).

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
        frames = []
        target = size
        bar = tqdm(paths, desc=f"loading {folder.name}", unit="frame", leave=False, disable=None if progress else True)
        for p in bar:
            im = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
            if im is None:
                raise SequenceError(f"image file {p} cannot be read as an image")
            if target is None:
                target = (im.shape[1], im.shape[0])
            frames.append(resize(im, target))
        return ImageSequence(np.stack(frames), tuple(p.name for p in paths), str(folder))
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
