"""Small synthetic datasets in the on-disk format of scenes.dataset, for fast env tests.

A route of ``length_m`` metres is a long panorama of smooth random texture; the frame at
arc length s is the window of the panorama starting at ``s * px_per_m``, so the same s
looks alike in every run. A run's condition changes brightness, contrast and noise; its
speed profile maps frame index to s.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from scenes.dataset import RunWriter, write_json_atomic

CONDITIONS = {
    "day": {"gain": 1.0, "bias": 0.0, "noise": 4.0},
    "dusk": {"gain": 0.7, "bias": 10.0, "noise": 8.0},
    "winter": {"gain": 0.6, "bias": 80.0, "noise": 8.0},
    "night": {"gain": 0.35, "bias": 5.0, "noise": 14.0},
}


def panorama(length_m: float, px_per_m: float, size: tuple[int, int], seed: int) -> np.ndarray:
    """An (H, L*px_per_m + W) float texture of smooth random blobs at a few scales."""
    w, h = size
    width = int(length_m * px_per_m) + w + 1
    rng = np.random.default_rng(seed)
    tex = np.zeros((h, width), np.float32)
    for cell, amp in ((4, 0.5), (12, 1.0), (30, 0.8)):
        small = rng.random((max(2, h // cell + 2), width // cell + 2)).astype(np.float32)
        tex += amp * cv2.resize(small, (width, h), interpolation=cv2.INTER_CUBIC)
    tex -= tex.min()
    return tex / tex.max() * 255.0


def speed_profile(kind: str, n: int, length_m: float, rng: np.random.Generator) -> np.ndarray:
    """Arc length of each of ``n`` frames covering the route."""
    if kind == "constant":
        return np.linspace(0.0, length_m, n)
    if kind == "desync":
        # varying speed with two stops: frame index and s no longer line up
        v = 1.0 + 0.6 * np.sin(np.linspace(0, 3 * np.pi, n) + rng.uniform(0, np.pi))
        for c in rng.choice(np.arange(n // 5, 4 * n // 5), size=2, replace=False):
            v[c : c + n // 20] = 0.0
        s = np.concatenate([[0.0], np.cumsum(v[:-1])])
        return s / s[-1] * length_m
    raise ValueError(kind)


def make_dataset(
    root: Path,
    runs: dict[str, dict[str, Any]] | None = None,
    *,
    test: str = "night",
    length_m: float = 200.0,
    size: tuple[int, int] = (64, 48),
    px_per_m: float = 3.0,
    seed: int = 0,
    conditions: dict[str, dict[str, float]] | None = None,
) -> Path:
    """Write a dataset folder; ``runs`` maps name -> {condition, profile, frames};
    ``conditions`` overrides entries of :data:`CONDITIONS`."""
    runs = runs or {
        "day": {"condition": "day", "profile": "constant", "frames": 120},
        "dusk": {"condition": "dusk", "profile": "constant", "frames": 100},
        "winter": {"condition": "winter", "profile": "constant", "frames": 110},
        "night": {"condition": "night", "profile": "desync", "frames": 140},
    }
    rng = np.random.default_rng(seed)
    tex = panorama(length_m, px_per_m, size, seed)
    w, h = size
    for k, (name, spec) in enumerate(runs.items()):
        cond = {**CONDITIONS, **(conditions or {})}[spec["condition"]]
        s = speed_profile(spec["profile"], spec["frames"], length_m, rng)
        poses = np.zeros((len(s), 8))
        poses[:, 0] = np.arange(len(s))
        poses[:, 1] = np.arange(len(s)) / 10.0
        poses[:, 2] = s
        poses[:, 3] = s  # a straight route along x
        poses[:, 4] = 0.5 * k  # lateral offset shows in y
        poses[:, 7] = 0.5 * k
        meta = {"condition": spec["condition"], "profile": spec["profile"], "camera": {"size": list(size)}}
        with RunWriter(root, name, meta) as wr:
            for sj in s:
                x0 = int(round(sj * px_per_m))
                window = tex[:, x0 : x0 + w]
                img = cond["gain"] * window + cond["bias"] + rng.normal(0, cond["noise"], window.shape)
                g = np.clip(img, 0, 255).astype(np.uint8)
                wr.add_frame(np.stack([g, g, (g * 0.9).astype(np.uint8)], axis=-1))
            wr.set_poses(poses)
    write_json_atomic(
        Path(root) / "dataset.json",
        {"runs": list(runs), "test": test, "seed": seed, "generator": "tests/placeenv/synthetic.py", "config": {"length_m": length_m, "size": list(size)}},
    )
    return Path(root)
