"""The descriptors' layouts, checked on hand-made images (issue 10: the paper's HOG, OpenABLE's LDB)."""
from __future__ import annotations

import numpy as np
import pytest

from aligner.descriptors import available, canonical, get_extractor


def _step_image(top: int = 0, bottom: int = 100) -> np.ndarray:
    # 60 x 90 px = 2 x 3 cells of 30 px; a horizontal step edge between rows 14 and 15
    im = np.full((60, 90), bottom, dtype=np.uint8)
    im[:15] = top
    return im


def test_hog_paper_layout_on_a_hand_made_image():
    d = get_extractor("hog-paper", {"cell_size": 30})(_step_image())[0].astype(np.float64)
    assert d.shape == (2 * 3 * 50,)  # cells x 50 bins, concatenated
    hist = d.reshape(2, 3, 50)  # cell rows, cell columns, bins
    # rows 14 and 15 see the step (centred differences: 100 each); the edge's gradient points
    # down (90 degrees), exactly between the bin centres 88.2 and 91.8: half a vote each
    for cx in range(3):
        expect = np.zeros(50)
        expect[[24, 25]] = 2 * 30 * 100 / 2
        np.testing.assert_allclose(hist[0, cx], expect, atol=0.05)  # float32 angles
    assert not hist[1].any()  # the lower cells are flat
    # unsigned orientation: the inverted edge gives the same histogram
    inv = get_extractor("hog-paper", {"cell_size": 30})(_step_image(100, 0))[0]
    np.testing.assert_allclose(inv, d, atol=1e-3)


def test_hog_paper_has_no_block_normalisation():
    ex = get_extractor("hog-paper", {"cell_size": 30})
    low = ex(_step_image(0, 50))[0]
    high = ex(_step_image(0, 100))[0]
    # raw magnitude-weighted histograms: double contrast, double descriptor
    np.testing.assert_allclose(high, 2 * low, rtol=1e-6)
    # a block- (or cell-) normalised HOG would not scale: the per-cell L2 option is that
    normed = get_extractor("hog-paper", {"cell_size": 30, "cell_norm": "l2"})
    np.testing.assert_allclose(normed(_step_image(0, 50)), normed(_step_image(0, 100)), rtol=1e-6)


def test_hog_paper_cell_size_follows_the_paper_and_crops_to_whole_cells():
    # 320 px wide -> the paper's 30 px at 960 scaled to 10 px: 32 x 18 cells on 320 x 185 (cropped)
    im = np.random.default_rng(0).integers(0, 255, (3, 185, 320), dtype=np.uint8)
    d = get_extractor("hog-paper")(im)
    assert d.shape == (3, 32 * 18 * 50) and d.dtype == np.float32
    with pytest.raises(ValueError, match="cell_norm"):
        get_extractor("hog-paper", {"cell_norm": "l1"})


def test_hog_keeps_its_old_meaning_under_an_honest_name():
    assert canonical("hog") == "hog-blocks" and canonical("hog-skimage") == "hog-blocks-skimage"
    assert {"hog", "hog-blocks", "hog-paper"} <= set(available())
    im = np.random.default_rng(1).integers(0, 255, (2, 120, 160), dtype=np.uint8)
    np.testing.assert_array_equal(get_extractor("hog")(im), get_extractor("hog-blocks")(im))
    # 9 bins x 2x2 cells per block: not the paper's 50 per cell
    assert get_extractor("hog")(im).shape[1] != get_extractor("hog-paper")(im).shape[1]


def _ldb_bits(d: np.ndarray) -> np.ndarray:
    return np.unpackbits(d, axis=-1, bitorder="little")  # OpenABLE: bit p is 1 << (p % 8) of byte p // 8


def test_able_descriptor_has_openable_layout():
    from aligner.baselines.ablem import default_conf
    from aligner.descriptors.binary import OPENABLE_BITS

    # a 64 x 64 frame (OpenABLE's patch size, so the resize keeps it): dark left, bright right
    im = np.zeros((1, 64, 64), dtype=np.uint8)
    im[:, :, 32:] = 200
    d = get_extractor("able")(im)
    # 2x2..5x5 grids: 6 + 36 + 120 + 300 cell pairs, 3 comparisons each = 1386; OpenABLE's
    # LDB (compiled with TRAINING) keeps selected_bits = 1384 of them: 173 bytes
    assert OPENABLE_BITS == 1384 and d.shape == (1, 173) and d.dtype == np.uint8
    bits = _ldb_bits(d[0])
    # 2x2 grid, cells 0 TL, 1 TR, 2 BL, 3 BR; per pair (0,1) (0,2) (0,3) (1,2) (1,3) (2,3) the
    # bits intensity, dx, dy are interleaved: the intensity bits are 0, 3, 6, 9, 12, 15 and
    # "sum_i > sum_j" holds only for (1, 2) (bright TR against dark BL)
    assert bits[[0, 3, 6, 9, 12, 15]].tolist() == [0, 0, 0, 1, 0, 0]
    # the dy bits: OpenABLE's 29-px cells split into 14 top and 15 bottom rows, so a uniform
    # bright cell has bottom - top = 200 * 29 > 0 and a dark one 0: only the pair (1, 2) has dy_i > dy_j
    assert bits[[2, 5, 8, 11, 14, 17]].tolist() == [0, 0, 0, 1, 0, 0]
    # ABLE-M uses it by default, the whole-patch LDB (1386 bits, 174 bytes) is an option
    assert default_conf["distance"] == "xor-bytes" and default_conf["frames"] == "L+1"
    assert get_extractor("able", {"layout": "whole-patch"})(im).shape == (1, 174)
    # mirrored frame (bright left): TL > TR, TL > BR and BL > BR
    mirrored = _ldb_bits(get_extractor("able")(im[:, :, ::-1].copy())[0])
    assert mirrored[[0, 3, 6, 9, 12, 15]].tolist() == [1, 0, 1, 0, 0, 1]


def test_every_descriptor_states_its_source_and_deviation():
    from aligner.descriptors import _REGISTRY, deviation_table

    table = deviation_table()
    for name, cls in _REGISTRY.items():
        assert cls.source and cls.deviation, name
        assert f"| {name} |" in table
    assert "| hog-blocks | hog |" in table  # the alias is named beside the honest name


@pytest.mark.parametrize("name", ["hog-paper", "hog-blocks", "seqslam"])
def test_describing_in_threads_gives_the_rows_of_one_call(name, monkeypatch):
    # align describes per_frame extractors in chunks on threads; the rows must be the ones
    # describing the whole stack at once gives, bit for bit, in order
    import sys

    from aligner.sequences import ImageSequence

    align_mod = sys.modules["aligner.align"]  # the module (the package's ``align`` is the function)

    rng = np.random.default_rng(5)
    seq = ImageSequence(rng.integers(0, 255, (37, 48, 64), dtype=np.uint8))
    ex = get_extractor(name)
    monkeypatch.setattr(align_mod, "frame_threads", lambda: 3)
    got = align_mod._describe(seq, ex, "test")
    assert got.tobytes() == ex(seq.images).tobytes() and got.shape[0] == 37
    assert get_extractor(name).per_frame == (name != "seqslam")  # seqslam: one call, on this thread


def _cell_histograms_per_pixel(images, cell, nbins=50, signed=False, chunk=4):
    """hog-paper's histograms as first written: arctan2 and the rest per pixel (the reference
    the tabulated :func:`~aligner.descriptors.hog.cell_histograms` must equal bit for bit)."""
    n, h, w = images.shape
    cy, cx = h // cell, w // cell
    out = np.empty((n, cy * cx * nbins), dtype=np.float64)
    span = 360.0 if signed else 180.0
    cell_of = ((np.arange(h) // cell)[:, None] * cx + (np.arange(w) // cell)[None, :]).ravel()
    for s in range(0, n, chunk):
        im = images[s : s + chunk].astype(np.float32)
        k = len(im)
        p = np.pad(im, ((0, 0), (1, 1), (1, 1)), mode="edge")
        gx = p[:, 1:-1, 2:] - p[:, 1:-1, :-2]
        gy = p[:, 2:, 1:-1] - p[:, :-2, 1:-1]
        mag = np.hypot(gx, gy).reshape(k, -1)
        ang = np.degrees(np.arctan2(gy, gx)).reshape(k, -1) % span
        pos = ang * (nbins / span) - 0.5
        lo = np.floor(pos)
        w_hi = pos - lo
        lo = lo.astype(np.int64) % nbins
        hi = (lo + 1) % nbins
        base = (np.arange(k)[:, None] * (cy * cx) + cell_of[None, :]) * nbins
        size = k * cy * cx * nbins
        hist = np.bincount((base + lo).ravel(), (mag * (1.0 - w_hi)).ravel(), size)
        hist += np.bincount((base + hi).ravel(), (mag * w_hi).ravel(), size)
        out[s : s + k] = hist.reshape(k, -1)
    return out.reshape(n, cy, cx, nbins)


@pytest.mark.parametrize("nbins, signed", [(50, False), (9, True), (7, False)])
def test_hog_paper_tabulated_votes_are_the_per_pixel_votes_bit_for_bit(nbins, signed, gardens_point):
    from aligner.descriptors.hog import cell_histograms
    from aligner.sequences import load_sequence

    rng = np.random.default_rng(3)
    noise = rng.integers(0, 256, (5, 40, 60), dtype=np.uint8)  # every gradient, the extremes included
    noise[0, :, ::2], noise[0, :, 1::2] = 0, 255
    noise[1, ::2], noise[1, 1::2] = 255, 0
    real = load_sequence(gardens_point / "night_right", size=(320, 180)).images[:9, :180, :320]
    for images, cell in ((noise, 10), (noise[:, :36, :56], 4), (real, 10)):
        got = cell_histograms(images, cell, nbins, signed)
        want = _cell_histograms_per_pixel(images, cell, nbins, signed)
        assert got.dtype == want.dtype and got.shape == want.shape
        assert got.tobytes() == want.tobytes()
    with pytest.raises(ValueError, match="uint8"):
        cell_histograms(noise.astype(np.float32), 10)
