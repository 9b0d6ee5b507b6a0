"""The report's sentences and tables from hand-made outputs: each says what its numbers say."""
from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

from aligner.descriptors import deviation_table
from placeenv.experiments import descriptors, kmax, references

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts"))
report = importlib.import_module("report")


def test_reorderings_are_every_other_order_of_all_references():
    assert references.reorderings(1) == []
    got = references.reorderings(3)
    assert len(got) == 5 and (0, 1, 2) not in got and len(set(got)) == 5
    assert all(sorted(p) == [0, 1, 2] for p in got)


def test_references_conf_orders_must_be_a_bool():
    import copy

    import pytest

    conf = copy.deepcopy(references.confs["quick"])
    conf["orders"] = "yes"
    with pytest.raises(references.ExperimentError, match="orders"):
        references.check_conf(conf)
    del conf["orders"]
    assert references.check_conf(conf)["orders"] is False  # absent: the subsets only, as before


def test_report_conf_covers_every_scenario():
    assert set(references.confs["report"]["scenarios"]) == {"iiith-like", "nordland-like", "stlucia-like"}


def test_coupling_locus_says_where_the_joint_network_loses():
    joint = {"k_max": 9, "p100r_paper": 0.70, "local_oracle": 0.97}
    pick = kmax.coupling_locus(joint, {"p100r_paper": 0.85, "local_oracle": 0.98})
    assert "in the global pick" in pick and "0.970 joint against 0.980 independent" in pick
    # the oracle falls by more than half the P@100R loss: the local matches are what got worse
    local = kmax.coupling_locus({**joint, "local_oracle": 0.88}, {"p100r_paper": 0.85, "local_oracle": 1.0})
    assert "in the local matches" in local
    assert kmax.coupling_locus({"k_max": 9, "p100r_paper": 0.7}, {"p100r_paper": 0.8}) == ""


def _summary(orders_min: float, orders_max: float) -> dict:
    rows = []
    for n, p in ((1, 0.80), (2, 0.90), (3, 0.85)):
        rows.append({"scenario": "s", "n": n, "references (in order)": "+".join("abc"[:n]), "p100r_paper": p,
                     "auc": p, "p100r_independent": 0.88, "local_oracle": 0.95, "mean_err_m": 1.0, "subsets": 1,
                     "p100r_mean": p, "p100r_min": p, "p100r_max": p, "p100r_independent_mean": 0.88,
                     "local_oracle_mean": 0.95, "auc_mean": p, "orders": 6 if n == 3 else 1,
                     "p100r_orders_mean": (orders_min + orders_max) / 2 if n == 3 else p,
                     "p100r_orders_min": orders_min if n == 3 else p, "p100r_orders_max": orders_max if n == 3 else p})
    return {"summary": rows}


def test_references_findings_state_the_spread_over_orders():
    (txt,) = references.findings(_summary(0.50, 0.95))
    assert "0.800, 0.900, 0.850 (not monotone)" in txt
    assert "Over all 6 orders of the 3 references the joint network gives 0.500 to 0.950" in txt
    assert txt.endswith("the coupling's effect depends on the order.")
    assert references.findings(_summary(0.50, 0.60))[0].endswith("every order is below the uncoupled network.")
    assert references.findings(_summary(0.90, 0.95))[0].endswith("no order is below the uncoupled network.")
    table = references.section(_summary(0.50, 0.95), ROOT)
    assert "orders min" in table and "| 6 | 0.500 | 0.950 |" in table


def _gardens_point(out: Path) -> Path:
    gp = out / "results" / "gardens_point"
    gp.mkdir(parents=True)
    names = ("maxflow", "maxflow:eta=0.5", "seqslam", "seqslam:whole", "random", "diagonal")
    # the paper's P@100R differs from R@1 here (some query unmatched), so the table must show the former
    panels = {lab: {"test": "day_right", "references": ["day_left"],
                    "rows": [{"name": m, "auc": 0.5, "recall@1": 0.111, "p_at_100r_paper": 0.1 * (i + 1) + k / 100}
                             for i, m in enumerate(names)]} for k, lab in enumerate("abc")}
    (gp / "paper_tol3.json").write_text(json.dumps({"panels": panels}))
    claims = [{"claim": "max-flow beats SeqSLAM", "setting": "paper", "rival_window": w, "holds": h}
              for w, h in (("same", True), ("same", False), ("whole", True))]
    (gp / "claims.json").write_text(json.dumps({"3": claims}))
    return out


def test_gardens_point_section_and_findings_read_the_papers_p100r_and_the_floor(tmp_path):
    out = _gardens_point(tmp_path)
    text = report.gardens_point_section(out)
    assert "diagonal P@100R" in text and "seqslam:whole P@100R" in text and "0.111" not in text
    assert "| max-flow beats SeqSLAM | paper | same | 1/2 |" in text
    assert "| max-flow beats SeqSLAM | paper | whole | 1/1 |" in text
    (f,) = report.gardens_point_findings(out)
    assert "eta = 0.01 0.100, 0.110, 0.120 in (a), (b), (c)" in f
    assert "over the whole reference 0.400, 0.410, 0.420" in f and "the trivial diagonal 0.600, 0.610, 0.620" in f


def test_descriptors_section_carries_the_deviation_table():
    d = {"rows": [{"scenario": "s", "feature": "hog", "method": "maxflow", "dims": 10, "p100r_paper": 0.5,
                   "auc": 0.5, "k_max": 3}]}
    assert deviation_table() in descriptors.section(d, ROOT)
