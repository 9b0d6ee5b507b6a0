"""The methods of ``compare`` and their configurations.

The named configurations :data:`confs` (every method in one search range; see
:mod:`aligner.compare` for what each is), the check that merges a configuration over the
defaults (:func:`check_conf`), choosing methods (:func:`select_methods`) and reading a
method variant from text (``"maxflow:eta=0.3,formulation=exact"``,
:func:`parse_method_spec`). Re-exported by :mod:`aligner.compare`.
"""
from __future__ import annotations

import copy
from typing import Any, Mapping, Sequence

import numpy as np

from .baselines import get_baseline

#: every method `compare` knows: the aligner and the baselines
METHODS = ("maxflow", "seqslam", "ablem", "nearest", "dag", "random", "diagonal")
#: methods that use ``--features`` instead of describing frames (the others need images)
FEATURE_METHODS = ("maxflow", "nearest", "dag")

#: the descriptor of max-flow, the DAG and nearest neighbour: align's default (one default
#: descriptor in every command, chosen on the suite's tuning half); the paper's row keeps
#: the paper's HOG
DESCRIPTOR = "hog"
PAPER_DESCRIPTOR = "hog-paper"


class CompareError(ValueError):
    """Bad input to a comparison (unknown method, mismatched lengths, ...); the message names it."""


def base_method(key: str) -> str:
    """``"maxflow:eta=0.5"`` -> ``"maxflow"``: a key after ``:`` names a variant with its own conf."""
    return key.split(":", 1)[0]


def parse_value(text: str) -> Any:
    """A configuration value from text: int, float, true/false, none, else the string."""
    t = text.strip()
    low = t.lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    if low in ("none", "null", "whole"):
        return None
    for cast in (int, float):
        try:
            return cast(t)
        except ValueError:
            pass
    return t


def split_method_list(text: str) -> list[str]:
    """``"maxflow:eta=0.3,formulation=exact,seqslam"`` -> ``["maxflow:eta=0.3,formulation=exact", "seqslam"]``.

    A comma starts a new method unless what follows is ``key=value`` without a colon before
    its ``=``: that continues the previous method's configuration.
    """
    out: list[str] = []
    for part in (p.strip() for p in str(text).split(",")):
        if not part:
            continue
        eq, colon = part.find("="), part.find(":")
        if out and eq > 0 and (colon < 0 or colon > eq) and ":" in out[-1]:
            out[-1] += "," + part
        else:
            out.append(part)
    return out


def method_keywords(name: str) -> set[str] | None:
    """The configuration keys a method accepts (``None``: the method checks its own).

    ``maxflow``: the keyword arguments of :func:`aligner.align.align`; a baseline: the keys
    of its ``default_conf``. Any method added to :data:`METHODS` gets the same treatment.
    """
    import inspect

    if name == "maxflow":
        from .align import align

        return {k for k, v in inspect.signature(align).parameters.items() if v.kind is v.KEYWORD_ONLY}
    try:
        return set(get_baseline(name).default_conf) | {"k_max"}
    except ValueError:
        return None


def parse_method_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """``"maxflow:eta=0.3,formulation=exact"`` -> ``("maxflow", {"eta": 0.3, "formulation": "exact"})``.

    Dotted keys reach nested dicts (``ablem:descriptor_conf.illumination_invariant=false``).
    Unknown methods or keys are a :class:`CompareError` naming them. A variant without
    ``=`` (``"seqslam:no-ce"``) parses to no options: only a named configuration knows it.
    """
    base, _, rest = spec.partition(":")
    base = base.strip()
    if base not in METHODS:
        raise CompareError(f"compare: unknown method {base!r} in {spec!r}; choose from {list(METHODS)}")
    opts: dict[str, Any] = {}
    known = method_keywords(base)
    for item in (x.strip() for x in rest.split(",") if x.strip()):
        if "=" not in item:
            if rest.count("=") == 0:
                return base, {}
            raise CompareError(f"compare: {spec!r}: {item!r} is not key=value")
        key, _, value = item.partition("=")
        key = key.strip()
        head = key.split(".", 1)[0]
        if known is not None and head not in known:
            raise CompareError(f"compare: {spec!r}: {base} has no option {head!r}; its options: {sorted(known)}")
        target = opts
        parts = key.split(".")
        for k in parts[:-1]:
            target = target.setdefault(k, {})
        target[parts[-1]] = parse_value(value)
    return base, opts

_BASE: dict[str, Any] = {
    "k_max": 5,
    "size": None,
    "seed": 0,
    "methods": {
        # the aligner's default, as align runs it (one exact search over every whole reference:
        # it has no window)
        "maxflow": {"formulation": "global", "solver": "auto", "descriptor": DESCRIPTOR},
        # the paper's settings, always their own labelled row
        "maxflow:paper": {"eta": 0.01, "formulation": "paper", "solver": "auto", "descriptor": PAPER_DESCRIPTOR},
        "dag": {"k_max": "same", "descriptor": DESCRIPTOR},
        "seqslam": {"k_max": "same"},
        "ablem": {"k_max": "same"},
        "nearest": {"k_max": "same", "descriptor": DESCRIPTOR},
        "random": {"k_max": "same"},
        # k = 0 only, in every window
        "diagonal": {"k_max": 0},
    },
    # methods also run on each reference alone (as published), besides "best over references"
    "per_reference": ["seqslam", "ablem"],
}


def _variant(k_max: int = 5, whole: Sequence[str] = ()) -> dict[str, Any]:
    """Every method in ``±k_max``, plus a labelled ``<method>:whole`` row for each of ``whole``."""
    conf = copy.deepcopy(_BASE)
    conf["k_max"] = k_max
    for name in whole:
        conf["methods"][f"{name}:whole"] = {**copy.deepcopy(conf["methods"][name]), "k_max": None}
    return conf


#: named configurations (see the module docstring)
confs: dict[str, dict[str, Any]] = {
    # every method inside ±5 frames of the diagonal (the paper's Fig. 11 window): on
    # synchronised data the window gives the answer away (a random guess in it scores
    # ~0.4, the diagonal 1.0), so it is a labelled choice, not the default
    "same-window": _variant(),
    "paper": _variant(whole=("seqslam", "ablem")),
    "wide": _variant(k_max=100, whole=("seqslam", "ablem", "nearest", "random")),
    # every method over the whole reference: the setting that tests matching, not the window
    # (max-flow's default finds its own band with a coarse pass; the paper's graph takes the
    # paper's rule, k_max = half the shortest reference)
    "whole": _variant(k_max=None),
}
#: the configuration ``compare`` runs unless told otherwise: VPR-Bench's retrieval over the
#: whole reference, so a score says how well a method matches, not how small the window is
DEFAULT_CONF = "whole"


def check_conf(conf: Mapping[str, Any]) -> dict[str, Any]:
    """A configuration merged over the defaults; unknown methods or keys are errors."""
    unknown = set(conf) - set(_BASE)
    if unknown:
        raise CompareError(f"compare: unknown configuration key(s) {sorted(unknown)}; known: {sorted(_BASE)}")
    out = copy.deepcopy(_BASE)
    for k, v in conf.items():
        out[k] = copy.deepcopy(v)
    bad = [m for m in out["methods"] if base_method(m) not in METHODS]
    if bad:
        raise CompareError(f"compare: unknown method(s) {bad}; choose from {list(METHODS)}")
    if not out["methods"]:
        raise CompareError("compare: no methods to run")
    bad = [m for m in out["per_reference"] if m not in out["methods"]]
    if bad:
        raise CompareError(f"compare: per_reference names method(s) {bad} that are not run")
    k = out["k_max"]
    if k is not None and (isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0):
        raise CompareError(f"compare: k_max must be None (whole reference) or an integer >= 0, got {k!r}")
    return out


def select_methods(conf: dict[str, Any], names: Sequence[str]) -> dict[str, Any]:
    """``conf`` restricted to the named methods (in the given order); unknown names are errors.

    A base name (``"seqslam"``) also keeps that method's labelled rows (``"seqslam:whole"``),
    so choosing methods never drops the explicitly labelled other-range rows of a conf.
    """
    bad = [n for n in names if base_method(n) not in METHODS]
    if bad:
        raise CompareError(f"compare: unknown method(s) {bad}; choose from {list(METHODS)}")
    methods: dict[str, Any] = {}
    for n in names:
        if n in conf["methods"]:  # a method or a named variant of this configuration
            methods[n] = copy.deepcopy(conf["methods"][n])
            if ":" not in n:  # a method name keeps its labelled rows (e.g. "seqslam:whole")
                for k in conf["methods"]:
                    if ":" in k and base_method(k) == n and k not in methods:
                        methods[k] = copy.deepcopy(conf["methods"][k])
            continue
        base, opts = parse_method_spec(n)
        if base not in conf["methods"] or (":" in n and not opts):
            raise CompareError(f"compare: method(s) {[n]} have no configuration here")
        methods[n] = _merge(conf["methods"][base], opts)
    out = copy.deepcopy(conf)
    out["methods"] = methods
    out["per_reference"] = [n for n in conf["per_reference"] if n in methods]
    return out


def _merge(base: Mapping[str, Any] | None, opts: Mapping[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(dict(base or {}))
    for k, v in opts.items():
        out[k] = _merge(out.get(k), v) if isinstance(v, dict) else v
    return out


__all__ = ["METHODS", "FEATURE_METHODS", "DESCRIPTOR", "CompareError", "confs", "DEFAULT_CONF", "base_method", "parse_value",
           "split_method_list", "method_keywords", "parse_method_spec", "check_conf", "select_methods"]
