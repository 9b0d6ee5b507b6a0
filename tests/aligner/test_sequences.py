from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from aligner.descriptors import available, extract, get_extractor
from aligner.sequences import SequenceError, load_sequence, parse_size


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
