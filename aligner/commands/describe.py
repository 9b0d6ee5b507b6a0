"""describe runs' frames once, into the descriptor cache that align and localise read

``placematch describe DIR [DIR ...] [--descriptor hog] [--size WxH]`` decodes every frame
of each run (on parallel threads: OpenCV releases the GIL), describes it, and stores the
descriptors in the descriptor cache (:class:`aligner.features.FeatureCache`), so a later
``align`` or ``localise`` of these runs decodes no frame. It prints, per run, the entry
and its manifest.

**Where, and why the cache rather than beside the frames.** A run's folder is an input:
datasets are often read-only (shared, mounted), and placematch never writes inside an input
(an output folder inside one is refused). The cache entry is the run's descriptors with
their manifest -- the frames' content digest (every frame's name and bytes), the frame
count, the extractor's name and conf, the working size, and the code version (the source
of the extractor and the decoding, numpy's and OpenCV's versions) -- written whole
(temporary file, then rename). ``align``/``localise`` look an entry up by that manifest, so
they reuse it exactly when it matches: a frame changed, added or removed, another
``--descriptor`` or ``--size``, or new code is a different key, and the stale entry is never
read (it is described again). Where the cache is: ``$PLACEMATCH_FEATURE_CACHE``, else
``~/.cache/placematch/features`` (see :mod:`aligner.features`); with the cache off there is
nowhere to keep them, and ``describe`` says so.

``--size`` must be the size ``align`` will work at: by default the run's native size shrunk
to 320 wide, as ``align`` does with this run as ``--test`` (``align`` describes every
reference at the test's size).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Sequence

from aligner.inputs import AlignError

#: what can be configured, by name (hloc's style: one dict of named configurations)
confs: dict[str, dict[str, Any]] = {
    "default": {"descriptor": "hog", "size": None, "threads": None},
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("folders", nargs="+", type=Path, metavar="DIR", help="a run: a folder of frames (repeat)")
    parser.add_argument("--descriptor", default="hog", help="descriptor extractor (default: hog, the default's)")
    parser.add_argument("--size", default=None,
                        help="WxH frames are resized to (default: as align with this run as --test: the native "
                             "size, shrunk to 320 wide if wider)")
    parser.add_argument("--threads", type=int, default=None,
                        help="decoding threads (default: one per core, at most 8; 1: serial)")


def check(conf: dict[str, Any], folders: Sequence[Path]) -> tuple[Any, Path, list[tuple[Path, list[Path], str]]]:
    """The extractor, the cache folder and every run's frames and content digest, every
    argument and every frame file checked (bytes whole, nothing decoded) before any work."""
    from aligner.descriptors import available, get_extractor, known
    from aligner.features import CACHE_ENV, FeatureCache, FrameDigests, cache_folder
    from aligner.sequences import frame_threads

    if not known(conf["descriptor"]):
        raise AlignError(f"--descriptor {conf['descriptor']!r} is unknown; available: {', '.join(available())}")
    extractor = get_extractor(conf["descriptor"])
    if getattr(extractor, "binary", False):
        raise AlignError(f"--descriptor {conf['descriptor']!r} is binary (Hamming): align does not use it")
    if conf.get("threads") is not None:
        try:
            frame_threads(conf["threads"])
        except ValueError as e:
            raise AlignError(f"--threads: {e}") from None
    folder = cache_folder(True)
    if folder is None:
        raise AlignError(f"the descriptor cache is off ({CACHE_ENV}=off, or its default place cannot be used): "
                         f"describe keeps descriptors only there; set {CACHE_ENV} to a folder")
    if FeatureCache(folder).describe_key("0" * 64, 1, extractor, (1, 1)) is None:
        raise AlignError(f"--descriptor {conf['descriptor']!r} is not cached (only the built-in extractors are): "
                         "align describes it every time")
    runs = []
    for f in folders:
        try:
            paths, digest = FrameDigests(folder).hash_images(Path(f), conf.get("threads"))
        except ValueError as e:
            raise AlignError(f"{f}: {e}") from None
        runs.append((Path(f), paths, digest))
    return extractor, folder, runs


def main(conf: dict[str, Any], folders: Sequence[Path]) -> list[dict[str, Any]]:
    """Describe every run of ``folders`` into the cache (unless its entry is there); per run
    its manifest, entry path, whether it was cached already, and the seconds it took."""
    from aligner.align import DEFAULT_WIDTH, PROGRESS_MIN_FRAMES, _describe
    from aligner.features import FeatureCache, cached_descriptors
    from aligner.sequences import SequenceError, image_size, load_sequence, working_size

    extractor, folder, runs = check(conf, folders)
    cache = FeatureCache(folder)
    out = []
    for run, paths, digest in runs:
        size = tuple(conf["size"]) if conf.get("size") else working_size(*image_size(run), max_width=DEFAULT_WIDTH)
        t = time.perf_counter()

        def describe(f: Path, on_bytes) -> Any:
            try:
                seq = load_sequence(f, size=size, threads=conf.get("threads"),
                                    progress=len(paths) >= PROGRESS_MIN_FRAMES, on_bytes=on_bytes)
            except SequenceError as e:
                raise AlignError(f"{f}: {e}") from None
            return _describe(seq, extractor, f.name)

        desc, hit = cached_descriptors(cache, run, digest, extractor, size, describe)
        key = cache.describe_key(digest, len(paths), extractor, size)
        entry = cache.path(key)
        if not entry.is_file():  # the frames changed while being described: not stored under the old digest
            raise AlignError(f"{run}: its frames changed while they were described; nothing was stored, run it again")
        out.append({"run": str(run), "frames": len(paths), "descriptor_length": int(desc.shape[1]),
                    "entry": str(entry), "cached_already": bool(hit), "seconds": time.perf_counter() - t,
                    "manifest": key})
    return out


def run(args: argparse.Namespace) -> int:
    from aligner.sequences import parse_size

    conf = {**confs["default"], "descriptor": args.descriptor, "threads": args.threads,
            "size": parse_size(args.size) if args.size is not None else None}
    for r in main(conf, args.folders):
        m = r["manifest"]
        what = "already cached" if r["cached_already"] else f"described in {r['seconds']:.2f} s"
        print(f"{r['run']}: {r['frames']} frames, {m['extractor']} at {m['size'][0]}x{m['size'][1]} "
              f"(D = {r['descriptor_length']}), {what} -> {r['entry']}")
        print("  manifest: " + json.dumps({k: m[k] for k in ("extractor", "conf", "size", "length", "frames", "code",
                                                             "format")}, sort_keys=True))
    return 0
