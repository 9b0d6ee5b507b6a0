"""The cost volume of eq. (1)."""
from __future__ import annotations

import numpy as np
import pytest

from aligner.costs import OUTSIDE_COST, ZERO_NORM_COST, CostError, cost_volume, inside_mask


def loop_volume(test: np.ndarray, refs: list[np.ndarray], k_max: int) -> np.ndarray:
    """Eq. (1) one node at a time."""
    out = np.empty((len(refs), len(test), 2 * k_max + 1))
    for i, r in enumerate(refs):
        for j in range(len(test)):
            for a in range(2 * k_max + 1):
                f = j + a - k_max
                if 0 <= f < len(r):
                    x, y = test[j], r[f]
                    out[i, j, a] = 1 - x @ y / (np.linalg.norm(x) * np.linalg.norm(y))
                else:
                    out[i, j, a] = OUTSIDE_COST
    return out


def test_matches_eq1_node_by_node():
    rng = np.random.default_rng(0)
    test = rng.standard_normal((23, 6))
    refs = [rng.standard_normal((17, 6)), rng.standard_normal((30, 6)), rng.standard_normal((5, 6))]
    C = cost_volume(test, refs, 4)
    assert C.shape == (3, 23, 9) and C.dtype == np.float64
    np.testing.assert_allclose(C, loop_volume(test, refs, 4), atol=1e-12)
    np.testing.assert_array_equal(C == OUTSIDE_COST, ~inside_mask(23, [17, 30, 5], 4))


@pytest.mark.parametrize("block", [1, 3, 7, 1000])
def test_banded_blocks_equal_one_product(block):
    rng = np.random.default_rng(1)
    test, ref = rng.standard_normal((50, 8)), rng.standard_normal((44, 8))
    np.testing.assert_allclose(cost_volume(test, [ref], 6, block=block), loop_volume(test, [ref], 6), atol=1e-12)


def test_float32_descriptors_are_close_to_float64():
    rng = np.random.default_rng(2)
    test, ref = rng.random((40, 500)), rng.random((40, 500))
    c64 = cost_volume(test, [ref], 5)
    c32 = cost_volume(test.astype(np.float32), [ref.astype(np.float32)], 5)
    assert c32.dtype == np.float64
    np.testing.assert_allclose(c32, c64, atol=1e-6)


def test_cost_properties():
    rng = np.random.default_rng(3)
    x = rng.random((12, 20))
    C = cost_volume(x, [x, 3.5 * x, -x], 2)
    np.testing.assert_allclose(C[0, :, 2], 0.0, atol=1e-12)  # a frame against itself
    np.testing.assert_allclose(C[1], C[0], atol=1e-12)  # cosine ignores magnitude
    np.testing.assert_allclose(C[2, :, 2], 2.0, atol=1e-12)  # opposite direction: worst
    assert ((C >= 0) & (C <= 2)).all()


def test_zero_norm_rows_cost_one():
    rng = np.random.default_rng(4)
    test = rng.random((6, 5))
    ref = rng.random((6, 5))
    test[2] = 0.0
    ref[4] = 0.0
    C = cost_volume(test, [ref], 2)
    assert (C[0, 2][C[0, 2] != OUTSIDE_COST] == ZERO_NORM_COST).all()  # blank test frame
    assert C[0, 4, 2] == ZERO_NORM_COST and C[0, 3, 3] == ZERO_NORM_COST  # blank reference frame
    assert C[0, 1, 2] != ZERO_NORM_COST


def test_k_max_beyond_the_sequences():
    rng = np.random.default_rng(5)
    C = cost_volume(rng.random((3, 4)), [rng.random((2, 4))], 6)
    assert C.shape == (1, 3, 13)
    assert (C[0] < OUTSIDE_COST).sum() == 6  # every (j, f) of 3 x 2 frames is within the band


GOOD = np.ones((4, 3))


@pytest.mark.parametrize(
    "test, refs, k_max, match",
    [
        (np.ones((0, 3)), [GOOD], 1, "test: no descriptors"),
        (GOOD, [], 1, "no reference"),
        (GOOD, [np.ones((0, 3))], 1, "reference 0: no descriptors"),
        (np.ones((4, 0)), [np.ones((4, 0))], 1, "test: descriptors have length 0"),
        (GOOD, [GOOD, np.ones((4, 0))], 1, "reference 1: descriptors have length 0"),
        (GOOD, [np.ones((4, 5))], 1, "reference 0: descriptor length 5 differs from the test's 3"),
        (np.array([[1.0, np.nan, 0.0]] * 4), [GOOD], 1, "test: descriptor of frame 0 has a non-finite value"),
        (GOOD, [np.array([[1.0, 1.0, 1.0], [np.inf, 0, 0]])], 1, "reference 0: descriptor of frame 1"),
        (np.ones(3), [GOOD], 1, "2-D"),
        (np.array([["a", "b"]]), [GOOD], 1, "numeric"),
        (GOOD.astype(bool), [GOOD], 1, "got dtype bool"),
        (GOOD, GOOD, 1, "list of"),
        (GOOD, [GOOD], -1, "k_max must be >= 0"),
        (GOOD, [GOOD], 1.5, "k_max must be a non-negative integer"),
        (GOOD, [GOOD], True, "k_max must be a non-negative integer"),
    ],
)
def test_bad_inputs_are_named(test, refs, k_max, match):
    with pytest.raises(CostError, match=match):
        cost_volume(test, refs, k_max)


def test_a_node_costs_the_same_to_the_bit_whatever_k_max_and_block():
    """BLAS results can change in the last bit with the shape of a product; the band's
    tiles have fixed shapes, so a node's cost does not depend on k_max or the block size."""
    rng = np.random.default_rng(7)
    test = rng.random((200, 300), dtype=np.float32)
    refs = [rng.random((230, 300), dtype=np.float32), rng.random((70, 300), dtype=np.float32)]
    wide = cost_volume(test, refs, 70)
    for k_max in [0, 3, 9, 20, 57]:
        for block in [None, 1, 64]:
            C = cost_volume(test, refs, k_max, block=block)
            np.testing.assert_array_equal(C, wide[..., 70 - k_max : 71 + k_max], err_msg=f"k_max={k_max} block={block}")
    # and the values are eq. (1): one plain product per reference, within float32 rounding
    for i, r in enumerate(refs):
        full = test.astype(np.float64) @ r.T.astype(np.float64)
        norms = np.linalg.norm(test.astype(np.float64), axis=1)[:, None] * np.linalg.norm(r.astype(np.float64), axis=1)[None]
        j = np.arange(len(test))[:, None]
        f = j + np.arange(141)[None] - 70
        inside = (f >= 0) & (f < len(r))
        expected = np.where(inside, 1 - (full / norms)[j, np.clip(f, 0, len(r) - 1)], OUTSIDE_COST)
        np.testing.assert_allclose(wide[i], expected, atol=2e-6)


def _without_numba(monkeypatch):
    from aligner import costs

    monkeypatch.setattr(costs, "_compiled", lambda: None)


@pytest.mark.parametrize("dtype, D", [(np.float32, 300), (np.float32, 37), (np.float64, 53), (np.float32, 5)])
def test_compiled_kernel_and_numpy_twin_agree_to_the_bit(monkeypatch, dtype, D):
    """Same lane order in both: the volume without numba is the volume with it, bit for bit
    (D not a multiple of the 16 lanes exercises the tail; zero rows the ZERO_NORM_COST path)."""
    from aligner import costs

    if costs._compiled() is None:
        pytest.skip("needs numba (the compiled side)")
    rng = np.random.default_rng(11)
    test = rng.standard_normal((41, D)).astype(dtype)
    refs = [rng.standard_normal((37, D)).astype(dtype), rng.standard_normal((9, D)).astype(dtype)]
    test[5] = 0
    refs[0][7] = 0
    jit = cost_volume(test, refs, 6)
    assert np.array_equal(jit, cost_volume(test, refs, 6))  # deterministic
    with monkeypatch.context() as mp:
        _without_numba(mp)
        twin = cost_volume(test, refs, 6, block=5)
    np.testing.assert_array_equal(jit, twin)
    with np.errstate(invalid="ignore"):
        expected = loop_volume(test.astype(np.float64), [r.astype(np.float64) for r in refs], 6)
    expected[np.isnan(expected)] = ZERO_NORM_COST  # a zero row's 0/0
    np.testing.assert_allclose(jit, expected, atol=2e-6 if dtype == np.float32 else 1e-12)


def test_band_cost_does_not_depend_on_the_band():
    """A node of band_cost is a function of its two rows only: any centres, any half width,
    the same bits, and the same as cost_volume's node for the same frames."""
    from aligner.costs import band_cost

    rng = np.random.default_rng(12)
    test = rng.random((120, 200), dtype=np.float32)
    ref = rng.random((150, 200), dtype=np.float32)
    test /= np.linalg.norm(test, axis=1, keepdims=True)
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    full = cost_volume(test, [ref], 150)[0]  # every (j, f) pair: f = j + a - 150
    j = np.arange(len(test))
    for centre, h in [(j, 3), (j, 40), (np.clip(2 * j - 30, 0, 149), 7), (np.full(120, 75), 0), ((j * 7) % 150, 12)]:
        C = band_cost(test, ref, centre, h)
        f = centre[:, None] + np.arange(2 * h + 1)[None] - h
        inside = (f >= 0) & (f < len(ref))
        np.testing.assert_array_equal(C[~inside], OUTSIDE_COST)
        jj = np.broadcast_to(j[:, None], f.shape)
        # unit rows: norms 1 in band_cost, ~1 in cost_volume; the dot products are the same bits
        np.testing.assert_allclose(C[inside], full[jj[inside], (f - jj + 150)[inside]], rtol=0, atol=1e-6)
        for block in [1, 64]:
            np.testing.assert_array_equal(band_cost(test, ref, centre, h, block=block), C)
    wide = band_cost(test, ref, j, 40)
    np.testing.assert_array_equal(band_cost(test, ref, j, 3), wide[:, 37:44])


def test_band_cost_twin_agrees_to_the_bit(monkeypatch):
    from aligner.costs import band_cost

    rng = np.random.default_rng(13)
    test, ref = rng.standard_normal((30, 70)), rng.standard_normal((25, 70))
    centre = np.clip(np.arange(30) // 2 + 3, 0, 24)
    C = band_cost(test, ref, centre, 4)
    with monkeypatch.context() as mp:
        _without_numba(mp)
        np.testing.assert_array_equal(band_cost(test, ref, centre, 4, block=7), C)


def test_band_cost_bad_half_width_is_named():
    from aligner.costs import band_cost

    with pytest.raises(CostError, match="half_width must be >= 0"):
        band_cost(np.ones((3, 2)), np.ones((3, 2)), np.arange(3), -1)


@pytest.mark.parametrize("m, n", [(1, 1), (23, 5), (24, 24), (25, 41), (49, 100), (100, 49), (130, 130)])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_tile_boundaries_match_eq1(m, n, dtype):
    """Test and reference lengths on and off whole tiles (a partial last tile, a reference
    shorter than the band or than one tile, tiles split by its ends), k_max inside the
    centre segment and past it: every node is eq. (1), and the tiles give each node the
    same bits whatever k_max and block."""
    from aligner import costs

    rng = np.random.default_rng(m * 1000 + n)
    test, ref = rng.standard_normal((m, 40)).astype(dtype), rng.standard_normal((n, 40)).astype(dtype)
    widest = costs.TILE_REACH + sum(costs.TILE_SIDES) + 1  # past every side width
    wide = cost_volume(test, [ref], widest)
    exact = loop_volume(test.astype(np.float64), [ref.astype(np.float64)], widest)
    np.testing.assert_allclose(wide, exact, atol=1e-12 if dtype == np.float64 else 2e-6)
    np.testing.assert_array_equal(wide == OUTSIDE_COST, ~inside_mask(m, [n], widest))
    for k_max in [0, 1, costs.TILE_REACH, costs.TILE_REACH + 1, costs.TILE_REACH + costs.TILE_SIDES[0] + 1]:
        for block in [None, 1, costs.TILE_ROWS + 1]:
            np.testing.assert_array_equal(cost_volume(test, [ref], k_max, block=block),
                                          wide[..., widest - k_max : widest + 1 + k_max], err_msg=f"k_max={k_max} block={block}")


def test_references_of_different_lengths_in_one_volume():
    """Each block of test rows meets every reference in turn: references shorter and longer
    than the test, and one of a single frame, each get the volume they get alone."""
    rng = np.random.default_rng(15)
    test = rng.random((150, 30), dtype=np.float32)
    refs = [rng.random((n, 30), dtype=np.float32) for n in (150, 7, 1, 260)]
    C = cost_volume(test, refs, 12)
    for i, r in enumerate(refs):
        np.testing.assert_array_equal(C[i], cost_volume(test, [r], 12)[0], err_msg=f"reference {i}")


@pytest.mark.parametrize("frames, frame, dim, bad, shown", [(20, 13, 4, np.inf, "inf"), (60, 41, 5, np.nan, "nan")])
def test_cost_volume_refuses_a_bad_reference_before_any_tile(monkeypatch, frames, frame, dim, bad, shown):
    """cost_volume's finite check (its norms pass) covers every reference before the first
    tile product, so a bad last reference costs no products."""
    from aligner import costs

    rng = np.random.default_rng(16)
    refs = [rng.random((frames, 8)) for _ in range(3)]
    refs[2][frame, dim] = bad

    def no_work(*args, **kwargs):
        raise AssertionError("a tile was multiplied before the bad reference was refused")

    monkeypatch.setattr(costs, "_tile_products", no_work)
    with pytest.raises(CostError, match=rf"reference 2: descriptor of frame {frame} has a non-finite value \({shown}\) at {dim}"):
        cost_volume(rng.random((frames, 8)), refs, 3)
    with pytest.raises(AssertionError, match="a tile was multiplied"):  # the patch is on the path it guards
        cost_volume(rng.random((frames, 8)), refs[:2], 3)
