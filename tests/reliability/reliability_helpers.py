"""Helpers for the reliability tests: small image folders, the process tree, a CLI runner."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def write_frames(folder: Path, n: int, size: tuple[int, int] = (40, 30), seed: int = 0, ext: str = ".png") -> Path:
    """``n`` smooth random grey frames ``000000<ext>...`` (a moving pattern, so matching has signal)."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    w, h = size
    base = cv2.GaussianBlur(rng.integers(0, 255, (h, w + n), dtype=np.uint8), (5, 5), 0)
    for i in range(n):
        cv2.imwrite(str(folder / f"{i:06d}{ext}"), base[:, i:i + w])
    return folder


def run_cli(*args: str, timeout: float = 60, **kw) -> subprocess.CompletedProcess:
    """``python -m placeenv.cli ARGS`` in a fresh process, this worktree first on the path."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), **kw.pop("env", {})}
    return subprocess.run([sys.executable, "-m", "placeenv.cli", *args], env=env, capture_output=True, text=True,
                          timeout=timeout, **kw)


def children(pid: int) -> set[int]:
    """Live (non-zombie) processes whose parent is ``pid``, from /proc."""
    out = set()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            out.add(int(d.name))
    return out


def alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"
