"""scripts/suite_report.py: several suite runs combined into one record (a later run's row
wins for the same case and method) and the section written from it, with methods that ran
on only some sources shown per source."""
from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import suite_report  # noqa: E402


def _row(case: str, method: str, acc: float, half: str = "check", auc: float | None = None, model: dict | None = None) -> dict:
    return {"case": case, "half": half, "method": method, "accuracy": acc, "frames": 100, "no_match_frames": 0 if auc is None else 10,
            "no_match_auc": auc, "seconds": 0.1, "model": model or {}}


def _write(folder: Path, methods: list[str], sources: list[str], rows: list[dict]) -> Path:
    folder.mkdir()
    (folder / "suite.json").write_text(json.dumps({"methods": methods, "sources": sources, "seeds": [0, 1], "rows": rows}))
    return folder


def test_combine_later_rows_win_and_the_section_shows_partial_methods(tmp_path):
    err = {"verdict": "model error", "gap_per_frame": 0.1, "energy_truth": 1, "energy_found": 0}
    a = _write(tmp_path / "a", ["default", "dag", "velocity"], ["nordland"], [
        _row("nordland/sync/x->y/s1", "default", 0.5, model=err),
        _row("nordland/sync/x->y/s1", "dag", 0.4),
        _row("nordland/sync/x->y/s1", "velocity", 0.3, model=err),
        _row("nordland/sync/x->y/s0", "default", 0.6, half="tuning", model=err),
        _row("nordland/sync/x->y/s0", "dag", 0.7, half="tuning"),
        _row("nordland/sync/x->y/s0", "velocity", 0.2, half="tuning", model={"verdict": "search error", "gap_per_frame": -0.1}),
    ])
    b = _write(tmp_path / "b", ["default", "dag"], ["generated"], [
        _row("generated/detour/p->q/s1", "default", 0.9, auc=0.97, model=err),
        _row("generated/detour/p->q/s1", "dag", 0.95),
        _row("generated/detour/p->q/s0", "default", 0.8, half="tuning", auc=0.91, model=err),
        _row("generated/detour/p->q/s0", "dag", 0.5, half="tuning"),
    ])
    c = _write(tmp_path / "c", ["default"], ["nordland"], [_row("nordland/sync/x->y/s1", "default", 0.55, model=err)])
    record = suite_report.combine([a, b, c])
    assert record["methods"] == ["default", "dag", "velocity"] and record["sources"] == ["nordland", "generated"]
    by = {(r["case"], r["method"]): r["accuracy"] for r in record["rows"]}
    assert by[("nordland/sync/x->y/s1", "default")] == 0.55 and len(record["rows"]) == 10
    text = suite_report.section(record)
    # check half: default mean (0.55 + 0.9) / 2, dag (0.4 + 0.95) / 2, velocity on nordland only
    assert "| check (2) | 0.725 | 0.675 | 0.300 |" in text
    assert "| generated | check | 1 | 0.900 | 0.950 | - |" in text
    assert "| nordland | tuning | 1 | 0.600 | 0.700 | 0.200 | 0.600 | 0 of 1 |" in text
    # the model check before and after, on the cases the previous default's model was checked
    assert "| tuning | 1 | 0 | 1 | 1 | 0 |" in text and "| check | 1 | 1 | 0 | 1 | 0 |" in text
