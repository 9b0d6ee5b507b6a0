"""The controlled experiments: one module per experiment, and the machinery they share.

``placeenv`` is the package allowed to import both :mod:`scenes` and :mod:`aligner`, so the
experiments live here; each ``scripts/ablate_*.py`` / ``scripts/experiment_speed.py`` is a
thin front end to one of them, and ``scripts/report.py`` composes their outputs.

The experiments (:data:`EXPERIMENTS`), each hloc-style -- a dict of named ``confs`` at the
top, a ``main(conf, out_dir, *, workers, progress)`` -- and each a list of independent
tasks (``make_tasks``: scenario x seed x setting), a module-level ``run_task`` mapping one
task to its row(s), and a separate reduce to tables and figures (``write_outputs``):

- :mod:`.kmax` -- the window half-width k_max on synchronised and desynchronised runs;
- :mod:`.eta` -- the occlusion weight eta and the formulation (paper vs exact);
- :mod:`.references` -- the number of reference runs, 1..N;
- :mod:`.descriptors` -- HOG, SeqSLAM thumbnails and ABLE-M bits in the same aligner;
- :mod:`.speed` -- the aligner's time against N, m and k_max (Table II).

The shared rooms, in pipeline order:

1. :mod:`.scenarios` -- scenario specs and scales (:data:`SCENARIOS`), rendered and cached;
2. :mod:`.features` -- cached per-run features (extractor + optional transform);
3. :mod:`.setups` -- a test run against references with metric ground truth, and its facts;
4. :mod:`.matchers` -- the max-flow aligner (optional seeded cost noise), baselines, energies;
5. :mod:`.metrics` -- :func:`aligner.metrics.summary` plus the paper's PR curve, AUC and Table I;
6. :mod:`.parallel` -- tasks -> results on the executor (local processes or a Dask cluster),
   cached per task (the one fan-out);
7. :mod:`.tables` -- CSV / Markdown / JSON / PNG writers; :mod:`.cli` -- the scripts' front end.

Every public name of the rooms is re-exported here, so ``from placeenv.experiments import
run_maxflow`` keeps working.
"""
from __future__ import annotations

from aligner.atomic import write_text_atomic
from scenes.dataset import load_dataset  # noqa: F401  (users read it from here too)

from .cli import experiment_cli
from .errors import ExperimentError
from .features import FEATURE_CACHE_VERSION, TRANSFORMS, feature_cache_key, feature_spec, is_float_feature, run_features
from .matchers import (BASELINE_FEATURES, cut_labels, exact_energy, local_oracle, noisy_costs, run_baseline,
                       run_maxflow, run_maxflow_independent, setup_costs, synthetic_runs)
from .metrics import evaluate, paper_auc, paper_pr_curve, paper_precision_at_full_recall, scaled_thresholds
from .parallel import resolve_workers, run_parallel, shared, task_cache
from .scenarios import (SCENARIOS, check_scenario, is_rendered, scenario_dataset, scenario_generator_config, scenario_plan,
                        scenario_path, scenarios)
from .setups import (SETUP_KEYS, Setup, check_entries, condition_name, covering_k_max, describe_setup, make_setup,
                     prepare_setups, required_shift, split_entry, true_drift, window_coverage)
from .tables import markdown_table, rows_to_csv, save_figure, versions, write_json_atomic, write_results

#: experiment -> (its module, its script in scripts/)
EXPERIMENTS: dict[str, tuple[str, str]] = {
    "kmax": ("placeenv.experiments.kmax", "ablate_kmax"),
    "eta": ("placeenv.experiments.eta", "ablate_eta"),
    "references": ("placeenv.experiments.references", "ablate_references"),
    "descriptors": ("placeenv.experiments.descriptors", "ablate_descriptors"),
    "speed": ("placeenv.experiments.speed", "experiment_speed"),
}

__all__ = [
    "SCENARIOS", "scenarios", "ExperimentError", "Setup", "check_scenario", "scenario_generator_config", "scenario_path",
    "is_rendered", "scenario_dataset", "scenario_plan",
    "feature_spec", "is_float_feature", "run_features", "condition_name", "make_setup", "SETUP_KEYS", "split_entry",
    "check_entries", "prepare_setups", "describe_setup", "required_shift", "true_drift",
    "covering_k_max", "window_coverage", "noisy_costs", "setup_costs", "run_maxflow", "run_maxflow_independent",
    "local_oracle", "run_baseline",
    "BASELINE_FEATURES", "cut_labels", "exact_energy", "paper_precision_at_full_recall", "paper_pr_curve",
    "paper_auc", "scaled_thresholds", "synthetic_runs",
    "evaluate", "run_parallel", "shared", "resolve_workers", "task_cache", "rows_to_csv", "markdown_table",
    "write_text_atomic", "write_json_atomic", "save_figure", "versions", "write_results", "experiment_cli",
    "EXPERIMENTS", "FEATURE_CACHE_VERSION", "TRANSFORMS", "feature_cache_key",
]
