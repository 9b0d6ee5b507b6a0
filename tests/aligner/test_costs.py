"""The cost volume of eq. (1)."""
from __future__ import annotations

import os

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


def test_band_cost_does_not_depend_on_the_band():
    """A node of band_cost is a function of its two rows only: any centres, any half width,
    the same bits, and cost_volume's node for the same frames to within its float32 rounding."""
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
        # exact cosines of rounded rows against cost_volume's float32 products: not the same bits
        np.testing.assert_allclose(C[inside], full[jj[inside], (f - jj + 150)[inside]], rtol=0, atol=1e-6)
        for block in [1, 64]:
            np.testing.assert_array_equal(band_cost(test, ref, centre, h, block=block), C)
    wide = band_cost(test, ref, j, 40)
    np.testing.assert_array_equal(band_cost(test, ref, j, 3), wide[:, 37:44])


def _exact_cost(x: np.ndarray, y: np.ndarray) -> float:
    """1 - cos of two unit rows from their rounded components in Python integers (no
    floating-point sum at all): what aligner.products promises every order gives."""
    from aligner.products import SCALE, UNSCALE

    qx = [int(v) for v in np.rint(x.astype(np.float64) * SCALE)]
    qy = [int(v) for v in np.rint(y.astype(np.float64) * SCALE)]
    dot = sum(a * b for a, b in zip(qx, qy))
    assert abs(dot) < 2**53  # so its float64 is exact
    return 1.0 - min(1.0, max(-1.0, float(dot) * UNSCALE))


def test_band_cost_is_the_exact_sum_of_rounded_products():
    """Every node equals the integer sum of its rows' rounded products, computed without
    floating point: nothing about BLAS's order can reach it (zero rows: cost 1)."""
    from aligner.costs import band_cost
    from aligner.windows import unit_rows

    rng = np.random.default_rng(13)
    test, ref = unit_rows(rng.standard_normal((30, 700))), unit_rows(rng.standard_normal((25, 700)))
    test[4] = 0
    centre = np.clip(np.arange(30) // 2 + 3, 0, 24)
    C = band_cost(test, ref, centre, 4)
    for j in range(30):
        for a in range(9):
            f = centre[j] + a - 4
            if 0 <= f < 25:
                assert C[j, a] == _exact_cost(test[j], ref[f]), (j, a)
            else:
                assert C[j, a] == OUTSIDE_COST
    assert (C[4][C[4] != OUTSIDE_COST] == ZERO_NORM_COST).all()
    for block in (1, 7, 1000):
        np.testing.assert_array_equal(band_cost(test, ref, centre, 4, block=block), C)


def test_band_cost_rounds_the_reference_in_chunks_without_changing_a_bit(monkeypatch):
    """The reference is rounded a chunk at a time and chunks the band has passed are
    dropped: spans across chunks, centres that go back (a dropped chunk rounded again) and
    any chunk size give the bits of one chunk holding everything."""
    from aligner import costs
    from aligner.windows import unit_rows

    rng = np.random.default_rng(17)
    test, ref = unit_rows(rng.standard_normal((60, 50))), unit_rows(rng.standard_normal((80, 50)))
    centres = [np.arange(60), np.minimum(np.arange(60) * 2, 79), (np.arange(60) * 37) % 80]
    monkeypatch.setattr(costs, "ROUNDED_CHUNK", 10**6)
    whole = [costs.band_cost(test, ref, c, 6, block=5) for c in centres]
    for chunk in (1, 3, 7, 16):
        monkeypatch.setattr(costs, "ROUNDED_CHUNK", chunk)
        for c, want in zip(centres, whole):
            np.testing.assert_array_equal(costs.band_cost(test, ref, c, 6, block=5), want)


def test_velocity_costs_do_not_depend_on_the_blas_thread_count(tmp_path):
    """The coarse pass's whole matrix and the fine band are the same bits with one BLAS
    thread and with two (float32 BLAS products were not: their sums' order follows the
    threads; measured on Gardens Point, the default command's scores moved in the 8th digit)."""
    import hashlib
    import subprocess
    import sys

    code = (
        "import numpy as np, hashlib; from aligner.windows import coarse_costs, unit_rows; "
        "from aligner.costs import band_cost; rng = np.random.default_rng(5); "
        "t = unit_rows(rng.random((300, 3000))); r = unit_rows(rng.random((320, 3000))); "
        "cc = coarse_costs(t, r); b = band_cost(t, r, np.arange(300), 10); "
        "print(hashlib.sha256(cc.z.tobytes() + cc.cosine.tobytes() + b.tobytes()).hexdigest())"
    )
    digests = set()
    for threads in ("1", "2"):
        env = {**os.environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads}
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
        assert out.returncode == 0, out.stderr
        digests.add(out.stdout.strip())
    assert len(digests) == 1, digests
    assert hashlib.sha256(b"").hexdigest() not in digests


def test_coarse_matrix_at_stride_one_is_the_band_costs_bits():
    """At stride 1 the velocity path reads its fine band from the coarse pass's matrix:
    the same bits band_cost computes on its own; at a larger stride there is no matrix."""
    from aligner.costs import band_cost, band_from_cosines
    from aligner.windows import coarse_costs, unit_rows

    rng = np.random.default_rng(8)
    t, r = unit_rows(rng.standard_normal((60, 90))), unit_rows(rng.standard_normal((70, 90)))
    cc = coarse_costs(t, r)
    assert cc.stride == 1
    centre = np.minimum(np.arange(60) + 3, 69)
    np.testing.assert_array_equal(band_from_cosines(cc.cosine, 0, centre, 6, 70), band_cost(t, r, centre, 6))
    assert coarse_costs(unit_rows(rng.standard_normal((1200, 8))), unit_rows(rng.standard_normal((900, 8)))).cosine is None


def test_exact_products_refuse_rows_that_are_not_unit():
    from aligner.products import ProductError, quantise

    with pytest.raises(ProductError, match="reference rows row 1 has length 2"):
        quantise(np.array([[1.0, 0.0], [2.0, 0.0]]), "reference rows")
    with pytest.raises(ProductError, match="test rows row 0 has length nan"):
        quantise(np.array([[np.nan, 0.0]]), "test rows")
    with pytest.raises(ProductError, match="2-D"):
        quantise(np.ones(3))
    # integer rows: their squares could wrap around (16**2 is 0 in int8) and pass the check
    with pytest.raises(ProductError, match="floating-point rows, got int8"):
        quantise(np.array([[16, 0]], dtype=np.int8))
    assert quantise(np.zeros((0, 4))).shape == (0, 4)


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


@pytest.mark.parametrize("dims", [3, 1152, 6912])
def test_single_precision_products_are_the_exact_integer_sums_in_any_order(dims):
    """aligner.products' float32 scheme: every partial sum is an exact float32 integer, so
    the BLAS product equals the int64 sum, and so does a product of the rows reversed in
    their components (another order of the same sums) and a row-by-row product."""
    from aligner.products import products32, quantise32, scale32

    rng = np.random.default_rng(dims)
    x = rng.normal(size=(40, dims))
    x[:, : max(1, dims // 10)] *= 30  # a few large components: partial sums near the bound
    unit = (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)
    unit[0] = 0  # a zero row
    a, Q = quantise32(unit[:20])
    b, Qb = quantise32(unit[20:])
    assert Q == Qb == scale32(dims) and Q < 2**12
    exact = a.astype(np.int64) @ b.astype(np.int64).T
    assert np.abs(exact).max() < 2**24
    got = products32(a, b)
    np.testing.assert_array_equal(got.astype(np.int64), exact)
    np.testing.assert_array_equal(products32(a[:, ::-1].copy(), b[:, ::-1].copy()), got)
    np.testing.assert_array_equal(np.stack([products32(a[i:i + 1], b)[0] for i in range(len(a))]), got)
    cos = got.astype(np.float64) / (Q * Q)
    np.testing.assert_allclose(cos, unit[:20].astype(np.float64) @ unit[20:].astype(np.float64).T, atol=2e-3)
    with pytest.raises(Exception, match="float32"):
        products32(a.astype(np.float64), b)
