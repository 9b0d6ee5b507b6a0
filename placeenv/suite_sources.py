"""The held-out suite's generated sources: long routes rendered once, on first use, into a cache the suite owns.

Here, not in :mod:`aligner.suite`, because rendering needs :mod:`scenes` and ``aligner`` does
not import it: the suite reaches this module by name (:data:`aligner.suite.GENERATOR`) only
when a generated source is asked for.

The real runs of the suite are short (Gardens Point, 200 frames) or few (Nordland, one
pair). A *family* here is one scenes preset rendered headless (``scenes.generate``, its
worker fan-out and progress bar) into ``<cache>/suite/<family>/native`` and the same frames
downsampled (``cv2.INTER_AREA``) into ``<cache>/suite/<family>/<W>x<H>``, each a
complete scenes dataset (``dataset.json``, ``<run>/frames/*.png``, ``poses.csv``). The
suite's sources (:data:`GENERATED`) name a family and one of its two sizes; they are
re-timed by indexing like the real ones, so the truth stays exact (the runs are
synchronised: frame ``j`` is the same place in every run).

The cache (``placematch_io.cache_root()``, ``$PLACEMATCH_CACHE`` if set):

- ``source.json`` records the family, the seed, the resolved configuration, the small
  size and the digest of what of them determines the frames (not the configuration's name
  or description); an entry whose digest is the configuration's is reused as it is
  (nothing rendered, nothing hashed again). The digest does not cover the renderer's code:
  a change there that alters the pixels is a new :data:`FORMAT`.
- Every folder of an entry carries the project's output manifest (each file's size and
  SHA-256; sub-folders marked as folders holding their own), so an entry whose digest is
  stale is replaced only when every file in it is one this module wrote, unchanged: a file
  it did not write (or one edited since) is refused, naming it, and nothing is deleted.
- A new entry is built in ``.<family>.partial`` beside it (rendering resumes there after
  a kill: ``scenes.generate`` keeps whole frames) and renamed into place when complete;
  a stale entry is swapped out in the same step and removed after. A lock file serialises
  processes building the same family.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any, Sequence

import placematch_io

from .scenario import _file_lock

#: the families: a scenes preset (with overrides) and the size of its downsampled copy
FAMILIES: dict[str, dict[str, Any]] = {
    "long-route": {"preset": "long-route", "overrides": {}, "small_size": (64, 32)},
}
#: the suite's generated sources (:data:`aligner.suite.GENERATED` lists their runs): name -> (family, "native" or "small")
GENERATED: dict[str, tuple[str, str]] = {
    "generated": ("long-route", "native"),
    "generated64": ("long-route", "small"),
}
#: what the layout of an entry is; a change makes every older entry stale
FORMAT = 1
SOURCE_FILE = "source.json"
NATIVE = "native"
#: hidden staging folder of an entry being built (``.<family>.partial``), and its record
STAGING_FILE = "staging.json"


class SourceError(ValueError):
    """A generated source that cannot be used: unknown, or its cache folder not ours to replace."""


# --------------------------------------------------------------------------- configuration


def family_config(family: str) -> dict[str, Any]:
    """The resolved scenes configuration of ``family`` (plain, editable)."""
    if family not in FAMILIES:
        raise SourceError(f"unknown generated family {family!r}; known: {', '.join(FAMILIES)}")
    from scenes.generate import check_config
    from scenes.presets import get_preset

    fam = FAMILIES[family]
    return check_config(get_preset(fam["preset"], fam["overrides"]))


def run_names(source: str) -> tuple[str, ...]:
    """The runs of a generated source, in its preset's order."""
    family, _ = _source(source)
    from scenes.presets import get_preset

    return tuple(get_preset(FAMILIES[family]["preset"], FAMILIES[family]["overrides"])["runs"])


def _source(source: str) -> tuple[str, str]:
    if source not in GENERATED:
        raise SourceError(f"unknown generated source {source!r}; known: {', '.join(GENERATED)}")
    return GENERATED[source]


def _small_name(family: str) -> str:
    w, h = FAMILIES[family]["small_size"]
    return f"{int(w)}x{int(h)}"


def record(family: str) -> dict[str, Any]:
    """The record of an entry: family, seed, configuration, small size, format, and the digest of
    what of it determines the frames (not the configuration's name or description: a reworded
    description renders nothing again)."""
    conf = family_config(family)
    fam = FAMILIES[family]
    body = {"family": family, "format": FORMAT, "preset": fam["preset"], "seed": int(conf["seed"]),
            "config": conf, "small_size": [int(v) for v in fam["small_size"]]}
    frames = {**body, "config": {k: v for k, v in conf.items() if k not in ("name", "description")}}
    text = json.dumps(frames, sort_keys=True, separators=(",", ":"))
    return {**body, "digest": hashlib.sha256(text.encode()).hexdigest()}


def entry_dir(family: str) -> Path:
    """The cache folder of a family (whether it exists yet or not)."""
    return placematch_io.cache_root() / "suite" / family


# --------------------------------------------------------------------------- manifests of a tree


def record_tree(folder: Path) -> None:
    """Write the output manifest into ``folder`` and every folder below it (deepest first):
    each file's size and SHA-256, each sub-folder marked as a folder with its own."""
    folder = Path(folder)
    subs = sorted(p for p in folder.iterdir() if p.is_dir() and not p.is_symlink())
    for sub in subs:
        record_tree(sub)
    files: dict[str, dict[str, Any]] = {}
    for p in sorted(folder.iterdir()):
        if p.name == placematch_io.MANIFEST:
            continue
        if p.is_dir() and not p.is_symlink():
            files[p.name] = {"folder": True, "size": 0, "sha256": ""}
        elif p.is_file() and not p.is_symlink():
            files[p.name] = placematch_io.file_record(p)
    placematch_io.write_manifest(folder, files)


def foreign_entry(folder: Path) -> Path | None:
    """The first path below ``folder`` that this module did not write (not in its folder's
    manifest, or changed since), or None when every entry is ours. A file recorded but gone
    is no obstacle (there is nothing left to protect)."""
    folder = Path(folder)
    manifest = placematch_io.read_manifest(folder)
    if manifest is None:
        return folder
    for p in sorted(folder.iterdir()):
        if p.name == placematch_io.MANIFEST:
            continue
        if not placematch_io.written_here(folder, p.name, manifest):
            return p
        if p.is_dir():
            bad = foreign_entry(p)
            if bad is not None:
                return bad
    return None


# --------------------------------------------------------------------------- the cache


def is_current(folder: Path, digest: str) -> bool:
    """Is ``folder`` a finished entry built for ``digest``? (its record and manifests; no hashing of frames)"""
    folder = Path(folder)
    manifest = placematch_io.read_manifest(folder)
    if manifest is None or not placematch_io.written_here(folder, SOURCE_FILE, manifest):
        return False
    try:
        rec = json.loads((folder / SOURCE_FILE).read_text())
    except (OSError, ValueError):
        return False
    if not isinstance(rec, dict) or rec.get("digest") != digest:
        return False
    return all((folder / v / placematch_io.DATASET_FILE).is_file() and (folder / v / placematch_io.MANIFEST).is_file()
               for v in rec.get("variants", ()))


def ensure_family(family: str, *, workers: int | None = None, progress: bool = True) -> Path:
    """The cache folder of ``family``, rendered and downsampled on first use (or when stale).

    Raises:
        SourceError: an unknown family, or a stale entry (or staging folder) holding a file
            this module did not write: named, nothing deleted. Raised before any rendering.
    """
    rec = record(family)
    final = entry_dir(family)
    if is_current(final, rec["digest"]):
        return final
    with _file_lock(final.with_name(f".{family}.lock")):
        if is_current(final, rec["digest"]):  # another process built it while we waited
            return final
        # a folder (or nothing) where something writable can be made; whose files are whose: below
        placematch_io.check_output_folder(final, "generated source cache")
        if final.exists() or final.is_symlink():
            bad = foreign_entry(final) if final.is_dir() and not final.is_symlink() else final
            if bad is not None:
                raise SourceError(
                    f"generated source cache {final} is stale (built for another configuration, or unfinished) and "
                    f"holds {bad}, which placematch did not write (or which changed since): not replacing it; move "
                    f"it away, or set PLACEMATCH_CACHE to another folder")
        staging = _staging(final, rec)
        _build(staging, family, rec, workers, progress)
        if final.exists():
            old = final.with_name(f".{family}.old-{os.getpid()}")
            os.rename(final, old)
            os.rename(staging, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(staging, final)
    return final


def _staging(final: Path, rec: dict[str, Any]) -> Path:
    """The staging folder of a new entry: resumed when it was started for the same digest,
    emptied when for another (if only ours is in it), created otherwise."""
    staging = final.with_name(f".{final.name}.partial")
    marker = staging / STAGING_FILE
    if staging.exists():
        try:
            started = json.loads(marker.read_text()).get("digest")
        except (OSError, ValueError, AttributeError):
            raise SourceError(f"{staging} exists but has no readable {STAGING_FILE} (not a staging folder "
                              "placematch started): not touching it; move it away") from None
        if started != rec["digest"]:
            shutil.rmtree(staging)  # a staging folder of an older configuration: marked ours
    if not staging.exists():
        staging.mkdir(parents=True)
        placematch_io.write_json_atomic(marker, {"digest": rec["digest"], "family": rec["family"]})
    return staging


def _build(staging: Path, family: str, rec: dict[str, Any], workers: int | None, progress: bool) -> None:
    from scenes.generate import main as generate

    # frames an interrupted build left (scenes.generate resumes them): the seconds below are this build's only
    resumed = sum(1 for _ in (staging / NATIVE).glob("*/frames/*.png")) + \
        sum(1 for _ in (staging / NATIVE).glob(".*.partial/frames/*.png"))
    t0 = time.perf_counter()
    generate(rec["config"], staging / NATIVE, workers=workers, progress=progress)
    render_seconds = time.perf_counter() - t0
    small = _small_name(family)
    t0 = time.perf_counter()
    downsample(staging / NATIVE, staging / small, tuple(rec["small_size"]), progress=progress)
    downsample_seconds = time.perf_counter() - t0
    (staging / STAGING_FILE).unlink()
    frames = {r: len(list((staging / NATIVE / r / "frames").glob("*.png"))) for r in rec["config"]["runs"]}
    body = {**rec, "variants": [NATIVE, small], "frames": frames, "written_by": "placeenv.suite_sources",
            "resumed_frames": resumed,
            "seconds": {"render": round(render_seconds, 1), "downsample": round(downsample_seconds, 1)}}
    placematch_io.write_json_atomic(staging / SOURCE_FILE, body)
    record_tree(staging)


def downsample(native: Path, out: Path, size: Sequence[int], progress: bool = True) -> Path:
    """A copy of the scenes dataset ``native`` with every frame resized to ``size`` (area
    averaging, as a camera of fewer pixels would see it); poses and run records copied,
    ``dataset.json`` stating the size and where the frames came from. Each file is written
    whole; a frame already there is written again (the result is the same bytes)."""
    import cv2
    from tqdm import tqdm

    from scenes.dataset import load_dataset, write_frame

    ds = load_dataset(native)
    w, h = (int(v) for v in size)
    total = sum(len(r) for r in ds.runs.values())
    with tqdm(total=total, unit="frame", desc=f"downsample {w}x{h}", disable=not progress) as bar:
        for name, run in ds.runs.items():
            frames = out / name / "frames"
            frames.mkdir(parents=True, exist_ok=True)
            for p in run.frame_paths():
                im = cv2.imread(str(p), cv2.IMREAD_COLOR)
                if im is None:
                    raise SourceError(f"frame {p} cannot be read")
                write_frame(frames / p.name, cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA)[..., ::-1])
                bar.update()
            for f in ("poses.csv", "run.json"):
                placematch_io.write_bytes_atomic(out / name / f, (run.path / f).read_bytes())
    meta = {**ds.meta, "size": [w, h], "downsampled_from": {"size": ds.meta.get("size"), "interpolation": "INTER_AREA"}}
    placematch_io.write_json_atomic(out / placematch_io.DATASET_FILE, meta)
    return out


# --------------------------------------------------------------------------- the suite's view


def variant_dir(source: str, *, workers: int | None = None, progress: bool = True) -> Path:
    """The dataset folder of a generated source (its family rendered on first use)."""
    family, variant = _source(source)
    entry = ensure_family(family, workers=workers, progress=progress)
    return entry / (NATIVE if variant == "native" else _small_name(family))


def run_folder(source: str, run: str, *, workers: int | None = None, progress: bool = True) -> Path:
    """The folder of one generated run's frames."""
    runs = run_names(source)
    if run not in runs:
        raise SourceError(f"generated source {source!r} has no run {run!r}; runs: {', '.join(runs)}")
    return variant_dir(source, workers=workers, progress=progress) / run / "frames"


def prepare(sources: Sequence[str], *, workers: int | None = None, progress: bool = True) -> None:
    """Render (or find) every generated family among ``sources``, before any case is built."""
    for family in dict.fromkeys(_source(s)[0] for s in sources if s in GENERATED):
        ensure_family(family, workers=workers, progress=progress)


def provenance(sources: Sequence[str]) -> dict[str, Any]:
    """Per generated source among ``sources``: its cache folder, family, seed, digest and frame counts."""
    out = {}
    for s in sources:
        if s not in GENERATED:
            continue
        family, variant = _source(s)
        rec = json.loads((entry_dir(family) / SOURCE_FILE).read_text())
        out[s] = {"folder": str(variant_dir(s, progress=False)), "family": family, "preset": rec["preset"],
                  "seed": rec["seed"], "digest": rec["digest"], "frames": rec["frames"],
                  "size": rec["config"]["size"] if variant == "native" else rec["small_size"]}
    return out
