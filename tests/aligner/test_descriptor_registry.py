"""Bring-your-own descriptors: a registered function and an installed entry point plug in by name."""
from __future__ import annotations

import json

import numpy as np
import pytest

import aligner
from aligner import descriptors
from aligner.descriptors import available, get_extractor, register


def column_means(images, bins=8):
    """A toy descriptor: mean brightness of ``bins`` vertical stripes."""
    n, h, w = images.shape
    return images[:, :, : w // bins * bins].reshape(n, h, bins, -1).mean(axis=(1, 3))


@pytest.fixture
def clean_registry():
    before = dict(descriptors._REGISTRY)
    yield
    descriptors._REGISTRY.clear()
    descriptors._REGISTRY.update(before)
    descriptors._entry_points_loaded = False


def test_register_a_function_with_options(clean_registry):
    register("stripes", column_means, default_conf={"bins": 8})
    assert "stripes" in available()
    images = np.random.default_rng(0).integers(0, 255, (5, 16, 32), dtype=np.uint8)
    np.testing.assert_allclose(get_extractor("stripes")(images), column_means(images), rtol=1e-6)
    assert get_extractor("stripes", {"bins": 4})(images).shape == (5, 4)
    with pytest.raises(ValueError, match="unknown option"):
        get_extractor("stripes", {"bins2": 4})
    # the aligner uses it like a built-in descriptor
    stack = np.random.default_rng(1).integers(0, 255, (12, 16, 32), dtype=np.uint8)
    result = aligner.align(stack, [stack], descriptor="stripes")
    assert result.info["descriptor"] == "stripes"
    np.testing.assert_array_equal(result.best_frame, np.arange(12))


def test_function_must_return_one_row_per_frame(clean_registry):
    register("broken", lambda images: np.zeros((1, 3)))
    with pytest.raises(ValueError, match=r"returned shape \(1, 3\) for 4 frames"):
        get_extractor("broken")(np.zeros((4, 8, 8), np.uint8))


def test_entry_point_descriptor(clean_registry, tmp_path, monkeypatch):
    (tmp_path / "myvpr.py").write_text(
        "import numpy as np\n"
        "def describe(images):\n"
        "    return images.reshape(len(images), -1)[:, ::7].astype(np.float32)\n"
    )
    dist = tmp_path / "myvpr-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: myvpr\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[placematch.descriptors]\nmyvpr = myvpr:describe\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    descriptors._entry_points_loaded = False
    assert "myvpr" in available()
    images = np.arange(2 * 4 * 7, dtype=np.uint8).reshape(2, 4, 7)
    np.testing.assert_array_equal(get_extractor("myvpr")(images), images.reshape(2, -1)[:, ::7])


def test_registered_descriptor_on_the_command_line(clean_registry, tmp_path):
    import cv2

    from placeenv.cli import main as cli

    register("stripes", column_means, default_conf={"bins": 8})
    rng = np.random.default_rng(2)
    for run in ("test", "ref"):
        (tmp_path / run).mkdir()
        for k in range(6):
            cv2.imwrite(str(tmp_path / run / f"{k}.png"), rng.integers(0, 255, (16, 32), dtype=np.uint8))
    assert cli(["align", "--test", str(tmp_path / "test"), "--ref", str(tmp_path / "ref"), "--descriptor", "stripes",
                "--out", str(tmp_path / "out")]) == 0
    params = json.loads((tmp_path / "out" / "alignment.json").read_text())["params"]
    assert params["descriptor"] == "stripes" and params["descriptor_conf"] == {"bins": 8}
