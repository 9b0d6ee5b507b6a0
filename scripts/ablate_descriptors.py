#!/usr/bin/env python
"""Experiment 4: HOG against the other registered extractors, inside the same max-flow aligner.

A thin front end: the experiment (its ``confs``, tasks and outputs) is
:mod:`placeenv.experiments.descriptors`; ``--help`` shows its documentation.

    .venv/bin/python scripts/ablate_descriptors.py --conf quick --out /tmp/desc
"""
from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from placeenv.experiments import descriptors as experiment  # noqa: E402
from placeenv.experiments.cli import script_main  # noqa: E402

confs, main = experiment.confs, experiment.main

if __name__ == "__main__":
    sys.exit(script_main(experiment, ROOT / "docs" / "results" / "descriptors"))
