"""What a fresh clone meets before any code runs: the install's build metadata, what it
shows while installing, what git ignores, and docs that name no one's machine."""
from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(sys.version_info < (3, 11), reason="tomllib")
def test_license_is_an_spdx_string() -> None:
    import tomllib

    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    # the {text = ...} table stops building with setuptools after 2027-02-18 (PEP 639)
    assert meta["project"]["license"] == "MIT"
    req = next(r for r in meta["build-system"]["requires"] if r.startswith("setuptools"))
    assert int(re.search(r">=(\d+)", req).group(1)) >= 77  # the first to read the SPDX string


def test_the_install_shows_progress() -> None:
    # a cold `make demo` spent minutes in a silent `pip --quiet`
    pip_lines = [line for line in (ROOT / "Makefile").read_text().splitlines() if "pip install" in line]
    assert pip_lines and not [line for line in pip_lines if "--quiet" in line or " -q " in line]


def test_the_rl_venv_is_ignored() -> None:
    assert ".venv-rl/" in (ROOT / ".gitignore").read_text().splitlines()


def test_scripts_name_no_machine_path() -> None:
    for script in ("train_agent.py", "bench_env.py"):
        doc = (ROOT / "scripts" / script).read_text().split('"""')[1]
        assert "/work/" not in doc, script
