"""Issue 25, item 5: the descriptor cache re-checks what it reads (finite values, an entry
file of the user's) and recomputes otherwise; a cache folder others could write is refused,
saying how to fix it."""
from __future__ import annotations

import io
import os
import warnings
from pathlib import Path

import numpy as np
import pytest

from aligner.align import _describe
from aligner.descriptors import get_extractor
from aligner.features import FeatureCache, FeatureCacheWarning, FeaturesError, cache_folder, cached_descriptors
from aligner.sequences import hash_images, load_sequence
from placeenv.cli import main as cli

from reliability_helpers import write_frames

SIZE = (40, 30)
OTHER_UID = 65534  # nobody


def _setup(tmp_path: Path, cache_dir: Path):
    folder = write_frames(tmp_path / "run", 12)
    cache = FeatureCache(cache_dir)
    extractor = get_extractor("hog")
    _, digest = hash_images(folder)
    key = cache.describe_key(digest, 12, extractor, SIZE)

    def describe(f, on_bytes):
        return _describe(load_sequence(f, size=SIZE, on_bytes=on_bytes), extractor, "run")

    good = describe(folder, lambda i, b: None)
    return folder, cache, extractor, digest, key, describe, good


def _replace_descriptors(path: Path, desc: np.ndarray) -> None:
    """Rewrite an entry's descriptors, keeping its key: what someone forging an entry writes."""
    with np.load(path, allow_pickle=False) as z:
        key = z["key"]
    buf = io.BytesIO()
    np.savez(buf, descriptors=desc, key=key)
    path.write_bytes(buf.getvalue())


def test_an_entry_holding_nan_is_recomputed_with_a_warning(tmp_path, _own_descriptor_cache):
    folder, cache, extractor, digest, key, describe, good = _setup(tmp_path, _own_descriptor_cache)
    cache.store(key, good)
    bad = good.copy()
    bad[3, 5] = np.nan
    _replace_descriptors(cache.path(key), bad)
    with pytest.warns(FeatureCacheWarning, match=r"entry .* holds non-finite values.*recomputed"):
        desc, hit = cached_descriptors(cache, folder, digest, extractor, SIZE, describe)
    assert not hit and np.array_equal(desc, good)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.array_equal(cache.load(key), good)  # rewritten: later commands are not stuck


@pytest.mark.skipif(os.geteuid() != 0, reason="making a file another user's needs root")
def test_a_forged_entry_of_another_user_is_not_used(tmp_path, _own_descriptor_cache):
    folder, cache, extractor, digest, key, describe, good = _setup(tmp_path, _own_descriptor_cache)
    cache.store(key, good)
    path = cache.path(key)
    _replace_descriptors(path, np.ones_like(good))  # the right key, the attacker's descriptors
    os.chown(path, OTHER_UID, OTHER_UID)
    with pytest.warns(FeatureCacheWarning, match=rf"{path} is not trusted \(it is owned by uid {OTHER_UID}"):
        desc, hit = cached_descriptors(cache, folder, digest, extractor, SIZE, describe)
    assert not hit and np.array_equal(desc, good)
    assert os.stat(path).st_uid == os.geteuid()  # replaced by the user's own entry


def test_a_cache_folder_writable_by_others_is_refused_with_the_fix(tmp_path, monkeypatch, capsys):
    shared = tmp_path / "shared-cache"
    shared.mkdir()
    shared.chmod(0o777)
    monkeypatch.setenv("PLACEMATCH_FEATURE_CACHE", str(shared))
    with pytest.raises(FeaturesError, match=rf"{shared} is not private: it is writable by group or others "
                                            r"\(mode 777\).*chmod -R go-w"):
        cache_folder()
    test, ref = write_frames(tmp_path / "t", 6), write_frames(tmp_path / "r", 6)
    with pytest.raises(SystemExit) as e:
        cli(["align", "--formulation", "velocity", "--test", str(test), "--ref", str(ref), "--k-max", "2", "--out", str(tmp_path / "out")])
    assert e.value.code == 2 and "is not private" in capsys.readouterr().err
    shared.chmod(0o700)
    assert cache_folder() == shared


@pytest.mark.skipif(os.geteuid() != 0, reason="making a folder another user's needs root")
def test_a_cache_folder_owned_by_another_user_is_refused(tmp_path, monkeypatch):
    theirs = tmp_path / "theirs"
    theirs.mkdir(mode=0o755)
    os.chown(theirs, OTHER_UID, OTHER_UID)
    monkeypatch.setenv("PLACEMATCH_FEATURE_CACHE", str(theirs))
    with pytest.raises(FeaturesError, match=rf"owned by uid {OTHER_UID}, not by you.*chown"):
        cache_folder()


def test_a_new_cache_folder_is_private(tmp_path, _own_descriptor_cache):
    folder, _, extractor, digest, key, describe, good = _setup(tmp_path, _own_descriptor_cache)
    cache = FeatureCache(tmp_path / "new" / "features")
    assert cache.store(key, good) is not None
    assert (tmp_path / "new" / "features").stat().st_mode & 0o777 == 0o700
