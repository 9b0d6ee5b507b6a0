"""The testbed is neither trivial nor impossible (nordland-like, single-frame HOG NN).

HOG is computed here with OpenCV's HOGDescriptor directly (scenes never imports
aligner, and neither does this test), with the paper's cell size: 30 px at 960 px width.
"""
from __future__ import annotations


import cv2
import numpy as np
import pytest

from scenes.dataset import load_dataset
from scenes.generate import main as generate
from scenes.presets import get_preset

pytestmark = pytest.mark.slow
TOLERANCE = 5.0  # metres


@pytest.fixture(scope="module")
def nordland(tmp_path_factory: pytest.TempPathFactory):
    # the preset at its own frame size, on a 400 m stretch, with summer seen twice
    # (another camera wobble) and winter
    conf = get_preset("nordland-like", {
        "route": {"length": 400.0},
        "runs": {"spring": None, "autumn": None,
                 "summer_again": {"condition": "summer", "camera": {"jitter_seed": 12}}},
    })
    return load_dataset(generate(conf, tmp_path_factory.mktemp("nordland") / "ds", workers=1, progress=False))


def hog(images: np.ndarray) -> np.ndarray:
    h, w = images.shape[1:3]
    cell = max(4, round(30 * w / 960))
    W, H = (w // (2 * cell)) * 2 * cell, (h // (2 * cell)) * 2 * cell
    d = cv2.HOGDescriptor((W, H), (2 * cell, 2 * cell), (2 * cell, 2 * cell), (cell, cell), 9)
    X = np.stack([d.compute(np.ascontiguousarray(im[:H, :W])).ravel() for im in images])
    return X / np.linalg.norm(X, axis=1, keepdims=True)


def nn_accuracy(ds, query: str, reference: str) -> float:
    q, r = ds[query], ds[reference]
    nn = np.argmax(hog(q.images(gray=True)) @ hog(r.images(gray=True)).T, axis=1)
    return float(np.mean(np.abs(r.s[nn] - q.s) <= TOLERANCE))


def test_single_frame_hog_is_neither_trivial_nor_impossible(nordland) -> None:
    assert nordland.meta["size"] == [320, 240] and len(nordland["summer"]) > 150
    same_season = nn_accuracy(nordland, "summer_again", "summer")
    across = nn_accuracy(nordland, "winter", "summer")
    print(f"HOG NN within {TOLERANCE:.0f} m: summer vs summer (other jitter) {same_season:.1%}, "
          f"winter vs summer {across:.1%}")
    assert same_season > 0.90
    assert across < same_season - 0.15  # clearly fewer
    assert across > 0.10  # and not hopeless: far above chance (a few frames of ~160)
