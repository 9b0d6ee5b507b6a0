"""The descriptor cache of ``placematch align``: hits equal fresh work byte for byte, any
change of content or conf misses, a corrupt entry is recomputed, off means off, and
concurrent writers never leave a half entry."""
from __future__ import annotations

import json
import os
import threading
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from aligner.align import _describe
from aligner import descriptors
from aligner.descriptors import get_extractor, register
from aligner.features import CACHE_ENV, FeatureCache, FeatureCacheWarning, cache_folder, cached_descriptors
from aligner.sequences import file_digest, frames_digest, hash_images, list_images, load_sequence
from placeenv.cli import main as cli_main

SIZE = (64, 48)


def write_run(folder: Path, n: int, seed: int, shift: int = 0) -> Path:
    """``n`` BMP frames of one textured strip (BMP: a pixel can change without the file's size)."""
    folder.mkdir(parents=True)
    world = cv2.GaussianBlur(np.random.default_rng(7).random((SIZE[1], 8 * (n + 20) + SIZE[0])).astype(np.float32),
                             (0, 0), 2.0)
    world = (255 * (world - world.min()) / (world.max() - world.min())).astype(np.uint8)
    noise = np.random.default_rng(seed)
    for f in range(n):
        x = 8 * (f + shift + 10)
        im = np.clip(world[:, x : x + SIZE[0]].astype(int) + noise.integers(-3, 4, (SIZE[1], SIZE[0])), 0, 255)
        cv2.imwrite(str(folder / f"frame{f}.bmp"), im.astype(np.uint8))
    return folder


@pytest.fixture
def runs(tmp_path):
    return (write_run(tmp_path / "test", 24, 0), write_run(tmp_path / "day", 24, 1, shift=1),
            write_run(tmp_path / "night", 20, 2, shift=-1))


def fresh(folder: Path, name: str = "hog", size=SIZE) -> np.ndarray:
    """What align() computes for the folder itself (no cache anywhere)."""
    return _describe(load_sequence(folder, size=size), get_extractor(name), folder.name)


def run_align(runs, out: Path, *extra: str) -> dict:
    test, *refs = runs
    argv = ["align", f"--test={test}", *(f"--ref={r}" for r in refs), f"--size={SIZE[0]}x{SIZE[1]}", "--no-plot",
            f"--out={out}", *extra]
    assert cli_main(argv) == 0
    return json.loads((out / "alignment.json").read_text())


def entries(folder: Path) -> list[Path]:
    return sorted(folder.glob("*.npz")) if folder.is_dir() else []


def test_a_hit_is_byte_for_byte_a_fresh_computation_and_the_outputs_do_not_change(runs, tmp_path, _own_descriptor_cache):
    cold = run_align(runs, tmp_path / "cold")
    assert cold["descriptor_cache"]["hits"] == [False, False, False]
    assert len(entries(_own_descriptor_cache)) == 3
    warm = run_align(runs, tmp_path / "warm")
    assert warm["descriptor_cache"]["hits"] == [True, True, True]
    assert warm["seconds"]["load"] == 0.0  # no frame decoded
    none = run_align(runs, tmp_path / "none", "--no-cache")
    assert none["descriptor_cache"] is None
    # the data outputs are the same bytes whichever way the descriptors came
    csv = {(tmp_path / k / "matches.csv").read_bytes() for k in ("cold", "warm", "none")}
    assert len(csv) == 1
    for k in ("params", "flow_value", "references"):
        assert cold[k] == warm[k] == none[k]
    extractor = get_extractor("hog")
    cache = FeatureCache(_own_descriptor_cache)
    for folder in runs:
        paths, digest = hash_images(folder)
        desc, hit = cached_descriptors(cache, folder, digest, extractor, SIZE, lambda *a: pytest.fail("described"))
        assert hit and desc.dtype == np.float32 and desc.tobytes() == fresh(folder).tobytes()


def test_the_digest_is_of_names_and_bytes(runs):
    folder = runs[0]
    paths, digest = hash_images(folder)
    assert digest == frames_digest(paths, [file_digest(p.read_bytes()) for p in paths])
    assert digest == hash_images(folder, threads=1)[1]  # threads change nothing
    assert digest != hash_images(runs[1])[1]
    paths[3].rename(folder / "frame99.bmp")  # same bytes, another order
    assert hash_images(folder)[1] != digest


def test_a_frame_changed_with_its_size_and_mtime_kept_misses(runs, tmp_path, _own_descriptor_cache):
    run_align(runs, tmp_path / "a")
    frame = runs[1] / "frame5.bmp"
    st = frame.stat()
    data = bytearray(frame.read_bytes())
    data[-100] ^= 0xFF  # one pixel
    frame.write_bytes(bytes(data))
    os.utime(frame, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert frame.stat().st_size == st.st_size and frame.stat().st_mtime_ns == st.st_mtime_ns
    record = run_align(runs, tmp_path / "b")
    assert record["descriptor_cache"]["hits"] == [True, False, True]
    cache = FeatureCache(_own_descriptor_cache)
    _, digest = hash_images(runs[1])
    desc, hit = cached_descriptors(cache, runs[1], digest, get_extractor("hog"), SIZE, lambda *a: pytest.fail("described"))
    assert hit and desc.tobytes() == fresh(runs[1]).tobytes()  # the new content's entry


def test_another_conf_size_or_extractor_misses(runs, tmp_path, _own_descriptor_cache):
    run_align(runs, tmp_path / "a")
    assert run_align(runs, tmp_path / "b", "--descriptor=hog-paper")["descriptor_cache"]["hits"] == [False] * 3
    test, *refs = runs
    argv = ["align", f"--test={test}", *(f"--ref={r}" for r in refs), "--size=32x24", "--no-plot",
            f"--out={tmp_path / 'c'}"]
    assert cli_main(argv) == 0
    assert json.loads((tmp_path / "c" / "alignment.json").read_text())["descriptor_cache"]["hits"] == [False] * 3
    cache = FeatureCache(_own_descriptor_cache)
    _, digest = hash_images(test)
    key = cache.describe_key(digest, 24, get_extractor("hog"), SIZE)
    assert cache.load(key) is not None
    for other in (cache.describe_key(digest, 24, get_extractor("hog", {"cell_size": 4}), SIZE),
                  cache.describe_key(digest, 24, get_extractor("hog", {"nbins": 12}), SIZE),
                  cache.describe_key(digest, 24, get_extractor("hog"), (64, 40)),
                  {**key, "code": "0" * 64}):  # another code version
        assert cache.path(other) != cache.path(key) and cache.load(other) is None


@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage", "other key"])
def test_a_corrupt_or_foreign_entry_is_recomputed_and_replaced(runs, tmp_path, _own_descriptor_cache, damage):
    cache = FeatureCache(_own_descriptor_cache)
    folder = runs[0]
    _, digest = hash_images(folder)
    extractor = get_extractor("hog")
    key = cache.describe_key(digest, 24, extractor, SIZE)
    good = fresh(folder)
    cache.store(key, good)
    path = cache.path(key)
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        path.write_bytes(bytes(data[: len(data) // 2]))
    elif damage == "flip":  # inside the descriptors' payload: only the zip's CRC-32 tells
        data[len(data) // 2] ^= 0x01
        path.write_bytes(bytes(data))
    elif damage == "garbage":
        path.write_bytes(b"not a zip")
    else:  # a whole entry of another key under this name: never a wrong hit
        other = {**key, "frames": "f" * 64}
        cache.store(other, good[:, ::-1].copy())
        os.replace(cache.path(other), path)
    with pytest.warns(FeatureCacheWarning, match="recomputed"):
        assert cache.load(key) is None
    with pytest.warns(FeatureCacheWarning):
        desc, hit = cached_descriptors(cache, folder, digest, extractor, SIZE,
                                       lambda f, on_bytes: _describe(load_sequence(f, size=SIZE, on_bytes=on_bytes),
                                                                     extractor, "t"))
    assert not hit and desc.tobytes() == good.tobytes()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert cache.load(key).tobytes() == good.tobytes()  # rewritten whole


def test_off_writes_nothing(runs, tmp_path, monkeypatch, _own_descriptor_cache):
    assert run_align(runs, tmp_path / "a", "--no-cache")["descriptor_cache"] is None
    assert entries(_own_descriptor_cache) == []
    for value in ("off", "OFF", "0", "no"):
        monkeypatch.setenv(CACHE_ENV, value)
        monkeypatch.setenv("PLACEMATCH_CACHE", str(tmp_path / "root"))
        assert cache_folder() is None
        assert run_align(runs, tmp_path / f"b{value}")["descriptor_cache"] is None
    assert entries(_own_descriptor_cache) == [] and not (tmp_path / "root").exists()


def test_the_default_folder_is_under_the_cache_root(monkeypatch, tmp_path):
    monkeypatch.delenv(CACHE_ENV)
    monkeypatch.setenv("PLACEMATCH_CACHE", str(tmp_path / "root"))
    assert cache_folder() == tmp_path / "root" / "features"
    assert cache_folder(enabled=False) is None
    assert not (tmp_path / "root").exists()  # asking creates nothing


def test_a_changed_folder_is_stored_under_what_was_described(runs, _own_descriptor_cache):
    """Frames rewritten between the check and the decoding: the entry is keyed by the bytes
    decoded, so the checked digest still misses and the new one hits the new content."""
    cache = FeatureCache(_own_descriptor_cache)
    folder = runs[0]
    _, checked = hash_images(folder)
    extractor = get_extractor("hog")

    def describe(f, on_bytes):
        cv2.imwrite(str(f / "frame0.bmp"), np.zeros(SIZE[::-1], np.uint8))  # changed after the check
        return _describe(load_sequence(f, size=SIZE, on_bytes=on_bytes), extractor, "t")

    desc, hit = cached_descriptors(cache, folder, checked, extractor, SIZE, describe)
    assert not hit
    assert cache.load(cache.describe_key(checked, 24, extractor, SIZE)) is None
    _, now = hash_images(folder)
    assert cache.load(cache.describe_key(now, 24, extractor, SIZE)).tobytes() == desc.tobytes() == fresh(folder).tobytes()


def test_concurrent_writers_and_readers_see_whole_entries_only(runs, _own_descriptor_cache):
    cache = FeatureCache(_own_descriptor_cache)
    folder = runs[0]
    _, digest = hash_images(folder)
    key = cache.describe_key(digest, 24, get_extractor("hog"), SIZE)
    good = fresh(folder)
    errors = []
    start = threading.Barrier(8)

    lock, done = threading.Lock(), []

    def writer():
        start.wait()
        try:
            for _ in range(15):
                assert cache.store(key, good) == cache.path(key)
        finally:  # a failed writer must not keep the readers reading
            with lock:
                done.append(1)

    def reader():
        start.wait()
        # read while the writers write (how many reads land before the first store is the
        # scheduler's business), and at least 60 times
        reads = 0
        while reads < 60 or len(done) < 4:
            got = cache.load(key)
            if got is not None and got.tobytes() != good.tobytes():
                errors.append("wrong bytes")
            reads += 1

    def guarded(fn):
        def run():
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("error", FeatureCacheWarning)  # a half entry would warn
                    fn()
            except BaseException as e:  # noqa: BLE001 - reported below
                errors.append(repr(e))
        return run

    threads = [threading.Thread(target=guarded(writer if i < 4 else reader)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    got = cache.load(key)  # and once every writer is done, the entry is there, whole
    assert got is not None and got.tobytes() == good.tobytes()
    assert [p.name for p in _own_descriptor_cache.iterdir()] == [cache.path(key).name]  # no temporaries left


def test_extractors_whose_code_is_not_ours_are_not_cached(runs, _own_descriptor_cache, monkeypatch):
    # registered on a copy of the registry: left in it, the toy extractor (no source, no
    # deviation) failed the registry's own checks in a later test of the same worker
    monkeypatch.setattr(descriptors, "_REGISTRY", dict(descriptors._REGISTRY))
    register("test-cache-mean", lambda images: images.reshape(len(images), -1).mean(axis=1, keepdims=True))
    cache = FeatureCache(_own_descriptor_cache)
    assert cache.describe_key("0" * 64, 24, get_extractor("test-cache-mean"), SIZE) is None
    _, digest = hash_images(runs[0])
    extractor = get_extractor("test-cache-mean")
    desc, hit = cached_descriptors(cache, runs[0], digest, extractor, SIZE,
                                   lambda f, on_bytes: extractor(load_sequence(f, size=SIZE).images))
    assert not hit and desc.shape == (24, 1) and entries(_own_descriptor_cache) == []


@pytest.mark.parametrize("env, extra, message", [
    ("", [], f"{CACHE_ENV} is set but empty"),
    ("FILE", [], f"{CACHE_ENV} "),
    (None, ["--no-cache", "--features=F"], "--no-cache: with --features no frame is described"),
])
def test_cli_cache_errors_exit_2_before_work(runs, tmp_path, monkeypatch, capsys, env, extra, message):
    if env is not None:
        blocker = tmp_path / "a_file"
        blocker.write_text("x")
        monkeypatch.setenv(CACHE_ENV, str(blocker) if env == "FILE" else env)
    feats = tmp_path / "feats"
    feats.mkdir()
    for r in runs:
        np.save(feats / f"{r.name}.npy", np.ones((len(list_images(r)), 4), np.float32))
    extra = [e.replace("F", str(feats)) if e.startswith("--features") else e for e in extra]
    test, *refs = runs
    out = tmp_path / "never"
    with pytest.raises(SystemExit) as e:
        cli_main(["align", f"--test={test}", *(f"--ref={r}" for r in refs), f"--out={out}", *extra])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


def _old(folder: Path, seconds: float = 60.0) -> None:
    """Set every frame's mtime in the past (its ctime stays now: utime changes it)."""
    t = os.stat(folder).st_mtime - seconds
    for p in folder.iterdir():
        os.utime(p, (t, t))


@pytest.fixture
def counted_reads(monkeypatch):
    from aligner import sequences

    reads = []
    real = sequences._whole_bytes
    monkeypatch.setattr(sequences, "_whole_bytes", lambda p, *a: reads.append(p.name) or real(p, *a))
    return reads


def test_frame_digests_skip_unchanged_files_and_equal_a_full_hash(runs, tmp_path, counted_reads, monkeypatch):
    """Once recorded (files older than RACY_SECONDS), a folder's digest comes from the index
    with no file read, and it is the digest of reading every byte."""
    from aligner.features import FrameDigests

    folder = runs[0]
    index = FrameDigests(tmp_path / "cache")
    monkeypatch.setattr(FrameDigests, "RACY_SECONDS", 0.0)  # the test's files were written just now
    full = hash_images(folder)[1]
    counted_reads.clear()
    assert index.hash_images(folder)[1] == full
    assert len(counted_reads) == 24  # first time: every file read
    counted_reads.clear()
    assert index.hash_images(folder, threads=1)[1] == full
    assert counted_reads == []


def test_frame_digests_see_a_rewrite_even_with_the_old_size_and_mtime(runs, tmp_path, counted_reads, monkeypatch):
    from aligner.features import FrameDigests

    folder = runs[0]
    monkeypatch.setattr(FrameDigests, "RACY_SECONDS", 0.0)
    index = FrameDigests(tmp_path / "cache")
    before = index.hash_images(folder)[1]
    p = folder / "frame3.bmp"
    st = p.stat()
    data = bytearray(p.read_bytes())
    data[-1] ^= 0xFF  # one pixel: same size
    p.write_bytes(bytes(data))
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns))  # mtime set back; ctime cannot be
    counted_reads.clear()
    after = index.hash_images(folder)[1]
    assert counted_reads == ["frame3.bmp"]
    assert after == hash_images(folder)[1] != before


def test_frame_digests_do_not_record_files_changed_just_now(runs, tmp_path, counted_reads):
    """A file whose times are within RACY_SECONDS is read every time (a change within the
    same clock tick could keep its times)."""
    from aligner.features import FrameDigests

    folder = runs[0]
    index = FrameDigests(tmp_path / "cache")
    index.hash_images(folder)  # the files were written just now: nothing trusted
    counted_reads.clear()
    index.hash_images(folder)
    assert len(counted_reads) == 24


def test_a_corrupt_or_foreign_index_is_rebuilt_and_a_bad_frame_is_still_named(runs, tmp_path, monkeypatch):
    from aligner.features import FrameDigests
    from aligner.sequences import SequenceError

    folder = runs[0]
    monkeypatch.setattr(FrameDigests, "RACY_SECONDS", 0.0)
    index = FrameDigests(tmp_path / "cache")
    full = index.hash_images(folder)[1]
    (path,) = list(index.folder.glob("*.json"))
    path.write_text("{not json")
    assert index.hash_images(folder)[1] == full
    record = json.loads(path.read_text())
    record["folder"] = "/elsewhere"  # an index of another folder (a hash clash) is not used
    record["files"] = {k: [*v[:4], "00" * 32] for k, v in record["files"].items()}
    path.write_text(json.dumps(record))
    assert index.hash_images(folder)[1] == full
    (folder / "frame5.bmp").write_bytes(b"")  # empty: read (its times changed) and named
    with pytest.raises(SequenceError, match="frame5.bmp"):
        index.hash_images(folder)


def test_align_records_the_digests_in_its_cache(runs, tmp_path, _own_descriptor_cache, monkeypatch, counted_reads):
    """The command hashes through the index: a second align reads one frame file only, the
    test's first, whose native size alignment.json records."""
    from aligner.features import FrameDigests

    monkeypatch.setattr(FrameDigests, "RACY_SECONDS", 0.0)
    first = run_align(runs, tmp_path / "a")
    counted_reads.clear()
    second = run_align(runs, tmp_path / "b")
    assert counted_reads == ["frame0.bmp"]
    assert second["descriptor_cache"]["hits"] == [True, True, True]
    assert (tmp_path / "a" / "matches.csv").read_bytes() == (tmp_path / "b" / "matches.csv").read_bytes()
    assert first["descriptor_cache"]["hits"] == [False, False, False]
