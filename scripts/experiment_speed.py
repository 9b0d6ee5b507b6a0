#!/usr/bin/env python
"""Experiment 5: the aligner's time against N, m and k_max, and the paper's Table II rows.

A thin front end: the experiment (its ``confs``, tasks and outputs) is
:mod:`placeenv.experiments.speed`; ``--help`` shows its documentation.

    .venv/bin/python scripts/experiment_speed.py --conf quick --out /tmp/speed
    .venv/bin/python scripts/experiment_speed.py --conf report   # docs/results/speed/
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

# before numpy loads OpenBLAS: a second BLAS thread on a shared machine spins while another
# process holds the core (see placeenv.experiments.speed). Once numpy is loaded (this
# module imported by a test or another script) it would change nothing here and only leak
# into child processes, whose BLAS would then round differently from this one's.
if "numpy" not in sys.modules:
    for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from placeenv.experiments import speed as experiment  # noqa: E402
from placeenv.experiments.cli import script_main  # noqa: E402

confs, main = experiment.confs, experiment.main

if __name__ == "__main__":
    sys.exit(script_main(experiment, ROOT / "docs" / "results" / "speed"))
