"""scripts/check_identical.py: what it hashes and how it compares (the full run is the script's own job)."""
from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
check = importlib.import_module("check_identical")


def test_times_and_the_cache_folder_do_not_count_everything_else_does(tmp_path):
    cache = tmp_path / "cache"
    a, b = tmp_path / "a", tmp_path / "b"
    for d, t, mean in ((a, "0.5", "0.25"), (b, "9.0", "0.25")):
        d.mkdir()
        (d / "speed.csv").write_text(f"experiment,N,total_s\ntable2,1,{t}\n")
        (d / "kmax.json").write_text(json.dumps({"dataset": f"{cache}/scenarios/x", "p100r": mean}))
    assert check._normalised(a / "speed.csv", cache) == check._normalised(b / "speed.csv", cache)
    assert b"<cache>/scenarios/x" in check._normalised(a / "kmax.json", cache)
    (b / "speed.csv").write_text("experiment,N,total_s\ntable2,2,0.5\n")  # what was timed changed
    assert check._normalised(a / "speed.csv", cache) != check._normalised(b / "speed.csv", cache)


def test_compare_names_every_differing_missing_and_new_file():
    before = {"g/a.png": "1", "g/b.png": "2", "e/k.csv": "3"}
    after = {"g/a.png": "1", "g/b.png": "X", "e/new.csv": "4"}
    assert check.compare(before, after) == ["differs: g/b.png", "missing: e/k.csv", "new:     e/new.csv"]
    assert check.compare(before, dict(before)) == []
    assert check.summary(before) == check.summary(dict(reversed(list(before.items()))))


def test_bad_arguments_exit_2(capsys):
    import pytest

    with pytest.raises(SystemExit) as e:
        check.main(["--against", "/no/such/manifest.json"])
    assert e.value.code == 2 and "no such file" in capsys.readouterr().err
