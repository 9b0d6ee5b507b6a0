"""run matchers on the held-out suite: long re-timed, partial and multi-reference cases, tuning and check halves

    placematch suite --out DIR [--methods default,dag,seqslam] [--method module:function]
                     [--seeds 0,1] [--sources nordland,gardens,generated,generated64] [--kinds sync,double,...]
                     [--workers N] [--quick]

The cases (:mod:`aligner.suite`) are built from the real runs in ``../shared/data`` (or
``--data DIR``) and from long generated runs (3 x 3,000 frames at 320x240 and at 64x32,
rendered once into the cache on first use with ``--workers`` processes:
:mod:`placeenv.suite_sources`) by indexing their descriptors: exact truth, no frame copied.
Even seeds are the tuning half, odd seeds the check half; the table shows both, side by side, with
the default's model check (is the truth's energy the lowest?). Writes, atomically,
``suite.md`` (the table), ``suite.json`` (every row, with the seed and the configuration)
and ``suite.png`` (every case's accuracy per method, both halves).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from placematch_io import add_force_argument, output_path

from ..atomic import OutputSet, check_output_folder, write_text_atomic
from ..suite import (GENERATED, KINDS, SHARED_DATA, SOURCES, SuiteError, build_cases, figure, generator, resolve_method,
                     run_suite, table, to_json)

OUTPUTS = ("suite.md", "suite.json", "suite.png")
#: the methods of a plain ``placematch suite``
DEFAULT_METHODS = "default,dag,dag-no-hidden,seqslam,nearest"
#: ``--quick``: a few cases of both halves (what ``make test`` runs)
QUICK = {"sources": "gardens", "kinds": "double,stop_go,detour,multi_ref", "seeds": "0,1"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=output_path,
                        help="output folder (created; an existing one only if placematch wrote it, or with --force)")
    add_force_argument(parser)
    parser.add_argument("--methods", default=None, help=f"comma-separated registered matchers (default {DEFAULT_METHODS})")
    parser.add_argument("--method", action="append", default=[], metavar="MODULE:FUNCTION",
                        help="also run FUNCTION(test_desc, [ref_desc, ...]) -> Matches from MODULE (repeat)")
    parser.add_argument("--seeds", default=None, help="case seeds (even: tuning half, odd: check half; default 0,1)")
    parser.add_argument("--sources", default=None, help=f"case sources ({', '.join(SOURCES)}; default all)")
    parser.add_argument("--kinds", default=None, help=f"case kinds ({', '.join(KINDS)}; default all)")
    parser.add_argument("--data", type=Path, default=None, help=f"the real data's folder (default {SHARED_DATA})")
    parser.add_argument("--quick", action="store_true", help="a few Gardens Point cases of both halves")
    parser.add_argument("--workers", type=int, default=None,
                        help="processes rendering a generated source on its first use (default: all cores)")
    parser.add_argument("--no-plot", action="store_true", help="write no suite.png")


def _list(text: str, flag: str) -> list[str]:
    items = [x.strip() for x in text.split(",") if x.strip()]
    if not items:
        raise SuiteError(f"{flag}: give at least one name")
    return items


def run(args: argparse.Namespace) -> int:
    full = {"sources": ",".join(SOURCES), "kinds": ",".join(KINDS), "seeds": "0,1"}
    for k, v in (QUICK if args.quick else full).items():  # what is given wins over --quick
        if getattr(args, k) is None:
            setattr(args, k, v)
    methods = _list(args.methods or DEFAULT_METHODS, "--methods") + list(args.method)
    for m in methods:
        resolve_method(m)  # unknown names fail here, before any frame is read
    try:
        seeds = [int(s) for s in _list(args.seeds, "--seeds")]
    except ValueError:
        raise SuiteError(f"--seeds must be comma-separated non-negative integers, got {args.seeds!r}") from None
    if any(s < 0 for s in seeds):
        raise SuiteError(f"--seeds must be non-negative, got {args.seeds!r}")
    sources = _list(args.sources, "--sources")
    for s in sources:
        if s not in SOURCES:
            raise SuiteError(f"--sources: unknown source {s!r}; known: {', '.join(SOURCES)}")
    kinds = _list(args.kinds, "--kinds")
    for k in kinds:
        if k not in KINDS:
            raise SuiteError(f"--kinds: unknown kind {k!r}; known: {', '.join(KINDS)}")
    if args.workers is not None and args.workers < 1:
        raise SuiteError(f"--workers must be a positive integer, got {args.workers}")
    root = args.data if args.data is not None else SHARED_DATA
    for s in (s for s in sources if s not in GENERATED):
        folder = root / SOURCES[s][0]
        if not folder.is_dir():
            raise SuiteError(f"--data: {folder} does not exist (the suite's real runs; see ../shared/data/README.md)")
    inputs = [("--data", root)]
    check_output_folder(args.out, "--out", OUTPUTS, args.force, inputs)
    generated = [s for s in sources if s in GENERATED]
    if generated:  # rendered once, reused after (the cache's record)
        generator().prepare(generated, workers=args.workers, progress=True)
    cases = build_cases(sources, seeds, kinds, data_root=root)
    results = run_suite(cases, methods, progress=True, data_root=root)
    text = table(results)
    record = {"methods": methods, "seeds": seeds, "sources": sources, "kinds": kinds,
              "halves": {"tuning": "even seeds", "check": "odd seeds"},
              "generated": generator().provenance(generated) if generated else {}, "rows": json.loads(to_json(results))}
    from ..global_align import model_conf

    record["default_model"] = model_conf()
    outputs = [o for o in OUTPUTS if not (args.no_plot and o.endswith(".png"))]
    with OutputSet(args.out, OUTPUTS, "--out", args.force, inputs) as tmp:
        write_text_atomic(tmp / "suite.md", text + "\n")
        write_text_atomic(tmp / "suite.json", json.dumps(record, indent=1) + "\n")
        if not args.no_plot:
            figure(results, tmp / "suite.png")
    print(text)
    print("wrote " + ", ".join(str(args.out / o) for o in outputs))
    return 0
