"""Issue 25, item 9: descriptors of extreme magnitude (x1e20 float32) give the costs of the
same descriptors at ordinary scale, not all-zero costs and a diagonal answer."""
from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import pytest

from aligner.features import FeaturesWarning, load_features
from placeenv.cli import main as cli
from placeenv.scenario import normalise_rows

from reliability_helpers import write_frames

M, SHIFT, D = 16, 3, 24


def _features(tmp_path: Path, scale: float) -> tuple[Path, Path]:
    rng = np.random.default_rng(0)
    world = rng.standard_normal((M + SHIFT, D)).astype(np.float32)
    test = world[SHIFT:] + 0.05 * rng.standard_normal((M, D)).astype(np.float32)  # test frame j = ref frame j+3
    ref = world[:M]
    f = tmp_path / f"s{scale:g}"
    f.mkdir()
    np.save(f / "test.npy", (test * scale).astype(np.float32))
    np.save(f / "ref.npy", (ref * scale).astype(np.float32))
    return f / "test.npy", f / "ref.npy"


def _best_frames(out: Path) -> list[int]:
    with open(out / "matches.csv", newline="") as f:
        return [int(r["best_frame"]) for r in csv.DictReader(f)]


def test_x1e20_descriptors_align_as_the_unscaled_ones(tmp_path):
    test, ref = write_frames(tmp_path / "test", M), write_frames(tmp_path / "ref", M)
    results = {}
    for scale in (1.0, 1e20, 1e-25):
        ft, fr = _features(tmp_path, scale)
        args = ["align", "--test", str(test), "--ref", str(ref), "--features", str(ft), "--features", str(fr),
                "--no-plot", "--out", str(tmp_path / f"out{scale:g}")]
        if scale == 1.0:
            assert cli(args) == 0
        else:
            with pytest.warns(FeaturesWarning, match=re.escape(str(ft)) + ".*rescaled, which changes no cosine cost"):
                assert cli(args) == 0
        results[scale] = _best_frames(tmp_path / f"out{scale:g}")
    interior = results[1.0][2:-4]
    assert sum(b - j == SHIFT for j, b in enumerate(interior, start=2)) >= 0.8 * len(interior)  # the shift, not k=0
    assert results[1e20] == results[1.0] and results[1e-25] == results[1.0]


def test_ordinary_rows_are_left_bit_for_bit(tmp_path):
    ft, _ = _features(tmp_path, 1.0)
    assert load_features(ft).tobytes() == np.load(ft).tobytes()


def test_the_env_normalises_huge_rows_to_unit_length():
    x = np.array([[3e20, 4e20], [0.0, 0.0], [3e-30, 4e-30]], dtype=np.float32)
    np.testing.assert_allclose(normalise_rows(x), [[0.6, 0.8], [0, 0], [0.6, 0.8]], rtol=1e-6)
