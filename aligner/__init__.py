"""aligner: image sequences -> matches.

The paper's 3D max-flow alignment of one test sequence to many references, its exact
variant, the SeqSLAM and ABLE-M baselines, and the field's metrics.

``align``, ``Alignment`` and ``align_costs`` are imported eagerly: the function
``aligner.align`` must shadow the submodule of the same name (import the module's
other names with ``from aligner.align import ...``). The rest loads on first use.
"""
from __future__ import annotations

import importlib
from typing import Any

from .align import Alignment, AlignError, align, align_costs
from .matches import Matches
from .sequences import ImageSequence, SequenceError, load_sequence

_LAZY = {
    "CostError": "costs",
    "cost_volume": "costs",
    "FlowNetwork": "network",
    "build_network": "network",
    "Cut": "solvers",
    "solve": "solvers",
    "load_truth": "truth",
    "open_dataset": "datasets",
    "load_features": "features",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module = importlib.import_module(f".{_LAZY[name]}", __name__)
        return getattr(module, name)
    raise AttributeError(f"module 'aligner' has no attribute {name!r}")


__all__ = ["Matches", "ImageSequence", "SequenceError", "load_sequence", "Alignment", "AlignError", "align", "align_costs", *_LAZY]
