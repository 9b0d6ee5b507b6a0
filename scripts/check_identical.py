#!/usr/bin/env python
"""Check that a refactor changed no output: every preset's demo-size dataset and every experiment's quick CSVs.

Records a *manifest* -- the SHA-256 of every file the project writes for a fixed set of
inputs -- and compares two of them file by file:

- every preset of :mod:`scenes.presets`, with its own seed and with seed 7, generated at
  ``--frames 6 --size 64x48 --workers 1`` (``placematch generate``): PNGs, poses, run.json,
  dataset.json;
- every experiment's ``--conf quick`` (:data:`placeenv.experiments.EXPERIMENTS`, through its
  ``scripts/`` front end, ``--workers 2``) in a fresh private cache: CSV, JSON, Markdown, PNG.
  The speed experiment measures times, so only its CSV's non-time columns are hashed;
  the descriptors experiment's extraction times are left out of its JSON and Markdown.

The cache folder is replaced by ``<cache>`` in text files, so manifests made in different
folders compare equal. Rendering goes through the local GL driver and the JSON records
package versions, so manifests compare between trees on *one* machine::

    python scripts/check_identical.py --baseline 80621a5       # that commit vs this tree
    python scripts/check_identical.py --record before.json     # this tree's manifest
    python scripts/check_identical.py --against before.json    # this tree vs a manifest

Exit code 0 when identical, 1 with the differing files listed, 2 on bad arguments.
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SEEDS = (None, 7)
GENERATE_ARGS = ["--frames", "6", "--size", "64x48", "--workers", "1", "--no-progress"]
SCRIPTS = ("ablate_kmax", "ablate_eta", "ablate_references", "ablate_descriptors", "experiment_speed")
PRESETS = ("nordland-like", "stlucia-like", "gardens-like", "iiith-like", "demo")


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _normalised(path: Path, cache: Path) -> bytes:
    """The bytes hashed for one output file (see the module docstring)."""
    data = path.read_bytes()
    if path.suffix in (".png", ".npy"):
        return data
    text = data.decode().replace(str(cache), "<cache>")
    if path.name == "speed.csv":  # times: keep what was timed, not how long it took
        rows = list(csv.reader(io.StringIO(text)))
        keep = [i for i, c in enumerate(rows[0]) if not c.endswith("_s")]
        return "\n".join(",".join(r[i] for i in keep) for r in rows).encode()
    if path.name == "descriptors.json":
        d = json.loads(text)
        d.pop("extraction_ms_per_frame", None)
        return json.dumps(d, sort_keys=True).encode()
    if path.name == "descriptors.md":
        return text.split("Extraction speed")[0].encode()
    return text.encode()


def _run(cmd: list[str], tree: Path, env: dict[str, str]) -> None:
    r = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"check_identical: {' '.join(cmd)} failed in {tree} (exit {r.returncode}):\n{r.stderr[-2000:]}")


def record(tree: Path, work: Path) -> dict[str, str]:
    """Generate and run everything with the code in ``tree``; the manifest (file -> sha256)."""
    env = {**os.environ, "PYTHONPATH": str(tree), "PLACEMATCH_CACHE": str(work / "cache")}
    py = sys.executable
    for preset in PRESETS:
        for seed in SEEDS:
            out = work / "generate" / f"{preset}-seed{'default' if seed is None else seed}"
            seed_args = [] if seed is None else ["--seed", str(seed)]
            _run([py, "-m", "placeenv.cli", "generate", preset, "--out", str(out), *GENERATE_ARGS, *seed_args], tree, env)
            print(f"generated {out.name}", file=sys.stderr)
    for script in SCRIPTS:
        _run([py, f"scripts/{script}.py", "--conf", "quick", "--out", str(work / "experiments" / script),
              "--workers", "2", "--quiet"], tree, env)
        print(f"ran {script} --conf quick", file=sys.stderr)
    manifest = {}
    for kind in ("generate", "experiments"):
        for f in sorted((work / kind).rglob("*")):
            if not f.is_file():
                continue
            rel = f.relative_to(work).as_posix()
            if kind == "experiments" and f.parent.name == "experiment_speed" and f.name != "speed.csv":
                continue  # times only
            if ".task-cache" in f.relative_to(work).parts:
                continue  # the per-task result cache: a means of resuming, not an output
            manifest[rel] = _digest(_normalised(f, work / "cache"))
    return manifest


def compare(before: dict[str, str], after: dict[str, str]) -> list[str]:
    """Files that differ, are missing or are new, one line each."""
    out = [f"differs: {k}" for k in sorted(set(before) & set(after)) if before[k] != after[k]]
    out += [f"missing: {k}" for k in sorted(set(before) - set(after))]
    out += [f"new:     {k}" for k in sorted(set(after) - set(before))]
    return out


def summary(manifest: dict[str, str]) -> str:
    """One hash for a whole manifest (for reports)."""
    return _digest(json.dumps(manifest, sort_keys=True).encode())


def _record_here(tree: Path) -> dict[str, str]:
    with tempfile.TemporaryDirectory(prefix="check-identical-") as tmp:
        return record(tree, Path(tmp))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--baseline", metavar="REV", help="a git revision to compare this tree with")
    g.add_argument("--record", type=Path, metavar="FILE", help="write this tree's manifest to FILE")
    g.add_argument("--against", type=Path, metavar="FILE", help="compare this tree with the manifest in FILE")
    args = p.parse_args(argv)
    if args.against is not None and not args.against.is_file():
        p.error(f"--against {args.against}: no such file")
    if args.baseline is not None:
        rev = subprocess.run(["git", "rev-parse", "--verify", f"{args.baseline}^{{commit}}"], cwd=ROOT,
                             capture_output=True, text=True)
        if rev.returncode != 0:
            p.error(f"--baseline {args.baseline!r}: not a git revision of {ROOT}")
        with tempfile.TemporaryDirectory(prefix="check-identical-base-") as tmp:
            base_tree = Path(tmp) / "tree"
            base_tree.mkdir()
            archive = subprocess.run(["git", "archive", rev.stdout.strip()], cwd=ROOT, capture_output=True, check=True)
            subprocess.run(["tar", "-x", "-C", str(base_tree)], input=archive.stdout, check=True)
            before = _record_here(base_tree)
            shutil.rmtree(base_tree)
    elif args.against is not None:
        before = json.loads(args.against.read_text())
    after = _record_here(ROOT)
    if args.record is not None:
        args.record.write_text(json.dumps(after, indent=1, sort_keys=True) + "\n")
        print(f"{len(after)} files, manifest {summary(after)} -> {args.record}")
        return 0
    diffs = compare(before, after)
    print(f"before: {len(before)} files, manifest {summary(before)}")
    print(f"after:  {len(after)} files, manifest {summary(after)}")
    for line in diffs:
        print(line)
    print("identical" if not diffs else f"{len(diffs)} file(s) differ")
    return 0 if not diffs else 1


if __name__ == "__main__":
    sys.exit(main())
