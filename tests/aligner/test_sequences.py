from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from aligner.descriptors import available, extract, get_extractor
from aligner.sequences import MAX_FRAME_THREADS, SequenceError, SequenceWarning, frame_threads, load_sequence, parse_size, read_frames


def _write(folder: Path, names: list[str], size=(40, 30)) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for n in names:
        cv2.imwrite(str(folder / n), rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8))


def test_folder_natural_order_and_resize(tmp_path):
    _write(tmp_path, ["img10.png", "img2.png", "img1.png"])
    _write(tmp_path, ["img3.png"], size=(80, 60))
    seq = load_sequence(tmp_path)
    assert seq.names == ("img1.png", "img2.png", "img3.png", "img10.png")
    assert seq.images.shape == (4, 30, 40) and seq.images.dtype == np.uint8
    seq2 = load_sequence(tmp_path, size=(20, 10))
    assert seq2.images.shape == (4, 10, 20)


def test_bad_sequences_name_the_culprit(tmp_path):
    with pytest.raises(SequenceError, match="does not exist"):
        load_sequence(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(SequenceError, match="holds no images"):
        load_sequence(tmp_path / "empty")
    bad = tmp_path / "bad"
    _write(bad, ["a.png"])
    (bad / "b.png").write_bytes(b"not an image")
    with pytest.raises(SequenceError, match="b.png"):
        load_sequence(bad)
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "readme.txt").write_text("hi")
    with pytest.raises(SequenceError, match="no images"):
        load_sequence(notes)
    with pytest.raises(SequenceError, match="empty"):
        load_sequence(np.zeros((0, 10, 10), np.uint8))
    with pytest.raises(SequenceError, match="size"):
        parse_size("320by240")


def _cos_sim(d: np.ndarray) -> np.ndarray:
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    return d @ d.T


def test_hog_registry_and_agreement():
    assert {"hog", "hog-skimage"} <= set(available())
    rng = np.random.default_rng(1)
    base = np.stack([cv2.GaussianBlur(rng.integers(0, 255, (120, 160), dtype=np.uint8), (9, 9), 3) for _ in range(6)])
    noisy = np.clip(base + rng.normal(0, 8, base.shape), 0, 255).astype(np.uint8)
    imgs = np.concatenate([base, noisy])
    a = extract(imgs, "hog")
    b = extract(imgs, "hog-skimage")
    assert a.shape == b.shape and a.dtype == np.float32
    # Bin and cell order differ between the libraries, but both see the same similarities:
    # each noisy copy's nearest neighbour is its original, and the similarity matrices agree.
    for d in (a, b):
        sim = _cos_sim(d)[6:, :6]
        assert (sim.argmax(axis=1) == np.arange(6)).all()
    iu = np.triu_indices(len(imgs), 1)
    assert np.corrcoef(_cos_sim(a)[iu], _cos_sim(b)[iu])[0, 1] > 0.8
    with pytest.raises(ValueError, match="unknown descriptor"):
        get_extractor("sift-ultra")
    with pytest.raises(ValueError, match="unknown option"):
        get_extractor("hog", {"cells": 3})


def _jpegs(folder: Path, n: int, size=(96, 64)) -> list[Path]:
    """Smooth random frames as JPEGs (decoding them exercises the JPEG path, as real data does)."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(3)
    paths = []
    for i in range(n):
        im = cv2.GaussianBlur(rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8), (5, 5), 2)
        paths.append(folder / f"f{i:03d}.jpg")
        cv2.imwrite(str(paths[-1]), im)
    return paths


@pytest.mark.parametrize("size", [None, (40, 30)])
def test_parallel_decoding_is_byte_identical_to_serial(tmp_path, size):
    _jpegs(tmp_path / "run", 23)
    _jpegs(tmp_path / "run", 1, size=(120, 80))  # f000 at another size: resized like the rest
    with pytest.warns(SequenceWarning, match="mixed sizes"):
        serial = load_sequence(tmp_path / "run", size, threads=1)
    for threads in (2, 5):
        with pytest.warns(SequenceWarning, match=r"mixed sizes \(22 differ from f000.jpg's 120x80"):
            par = load_sequence(tmp_path / "run", size, threads=threads)
        assert par.names == serial.names
        assert par.images.dtype == np.uint8 and par.images.tobytes() == serial.images.tobytes()
    # and both are what decoding one file at a time gives
    first = cv2.imread(str(tmp_path / "run" / "f005.jpg"), cv2.IMREAD_GRAYSCALE)
    want = first if size is None and first.shape == serial.images.shape[1:] else cv2.resize(
        first, (serial.images.shape[2], serial.images.shape[1]), interpolation=cv2.INTER_AREA)
    assert np.array_equal(serial.images[5], want)


def test_parallel_colour_frames_equal_serial(tmp_path):
    from aligner.baselines import load_colour

    paths = _jpegs(tmp_path / "run", 9)
    rgb, native = read_frames(paths, (48, 32), rgb=True, threads=1)
    assert rgb.shape == (9, 32, 48, 3) and native == [(96, 64)] * 9
    assert np.array_equal(rgb[4], cv2.cvtColor(cv2.resize(cv2.imread(str(paths[4])), (48, 32), interpolation=cv2.INTER_AREA),
                                               cv2.COLOR_BGR2RGB))
    assert load_colour(tmp_path / "run", (48, 32)).tobytes() == rgb.tobytes()


@pytest.mark.parametrize("threads", [1, 4])
def test_an_unreadable_frame_gives_the_same_error_with_threads(tmp_path, threads):
    paths = _jpegs(tmp_path / "run", 12)
    paths[7].write_bytes(b"\xff\xd8\xff" + b"garbage" * 10 + b"\xff\xd9")  # whole-looking, not decodable
    paths[9].write_bytes(b"")  # a later bad frame: the first in order is the one named
    with pytest.raises(SequenceError, match=r"image file .*f007\.jpg cannot be read as an image$"):
        load_sequence(tmp_path / "run", threads=threads)


def test_thread_count_is_checked():
    with pytest.raises(SequenceError, match="threads must be a positive integer"):
        frame_threads(0)
    assert 1 <= frame_threads() <= MAX_FRAME_THREADS and frame_threads(3) == 3


def test_a_jpeg_is_whole_only_with_an_end_marker_after_its_last_scan(tmp_path):
    from aligner.sequences import _incomplete

    im = cv2.GaussianBlur(np.random.default_rng(0).integers(0, 255, (64, 96), dtype=np.uint8), (5, 5), 2)
    for progressive in (0, 1):  # a progressive JPEG has many scans, each one 0xFFDA
        data = cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_PROGRESSIVE, progressive])[1].tobytes()
        assert data.count(b"\xff\xda") >= (2 if progressive else 1)
        assert _incomplete(data) is None
        assert "truncated" in _incomplete(data[: len(data) // 2])
        assert "truncated" in _incomplete(data[:-2])  # the end marker itself cut off
        assert "truncated" in _incomplete(data + b"\xff\xda\x00\x0c" + b"\x01" * 20)  # a scan begun after it


@pytest.mark.parametrize("ext,flags", [(".jpg", []), (".jpg", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]), (".png", [])])
@pytest.mark.parametrize("shape", [(37, 53), (1, 1), (480, 640), (3, 1000)])
def test_header_size_is_the_decoded_size(ext, flags, shape):
    """The size read from a JPEG/PNG header (no decoding, no OpenCV import) is the decoder's."""
    from aligner.sequences import header_size

    img = (np.arange(shape[0] * shape[1]) % 251).astype(np.uint8).reshape(shape)
    ok, buf = cv2.imencode(ext, img, flags)
    assert ok
    data = buf.tobytes()
    im = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert header_size(data) == (im.shape[1], im.shape[0]) == (shape[1], shape[0])


def test_header_size_leaves_exif_and_other_formats_to_the_decoder(tmp_path):
    """A JPEG with EXIF (it may carry an orientation that turns the frame) and a format the
    header reader does not know give None; image_size then decodes, and names a bad file."""
    from aligner.sequences import header_size, image_size

    img = np.zeros((20, 30), np.uint8)
    jpg = cv2.imencode(".jpg", img)[1].tobytes()
    exif = b"Exif\x00\x00" + b"MM\x00\x2a\x00\x00\x00\x08" + b"\x00" * 6
    with_exif = jpg[:2] + b"\xff\xe1" + (len(exif) + 2).to_bytes(2, "big") + exif + jpg[2:]
    assert header_size(with_exif) is None
    assert cv2.imdecode(np.frombuffer(with_exif, np.uint8), cv2.IMREAD_GRAYSCALE).shape == (20, 30)
    assert header_size(cv2.imencode(".bmp", img)[1].tobytes()) is None
    assert header_size(b"\xff\xd8\xff") is None and header_size(b"") is None
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "a.jpg").write_bytes(with_exif)
    assert image_size(folder) == (30, 20)
    (folder / "a.jpg").write_bytes(b"\xff\xd8 not a jpeg")
    with pytest.raises(SequenceError, match="a.jpg"):
        image_size(folder)


def test_header_size_on_the_real_frames(gardens_point):
    from aligner.sequences import header_size, list_images, read_image

    for run in ("day_left", "night_right"):
        for p in list_images(gardens_point / run)[:3]:
            im = read_image(p)
            assert header_size(p.read_bytes()) == (im.shape[1], im.shape[0])
