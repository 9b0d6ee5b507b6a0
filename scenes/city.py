"""A synthetic city for scale tests: descriptors (not rendered frames) of runs up to 10^6 frames, with exact truth.

Rendering 10^6 frames takes hours (``docs/SCALING.md``: ~25-140 ms a frame); the aligner's
scale is tested on what it reads instead, the descriptors, made from a model of a place:

- **a place field** along one route of ``route_m`` metres: the descriptor of the place at
  arc length ``x`` is a smooth field (seeded Gaussian knots every ``coarse_knot_m``
  metres, linearly interpolated) plus a finer one (knots every ``fine_knot_m``), so nearby
  places look alike and distant ones do not, as along a street;
- **a condition per run** (season, time of day): a fixed seeded linear map near the
  identity, an offset every frame of the run shares, and per-frame noise;
- **a speed profile per run**: a smooth seeded log-speed (sum of sinusoids of random
  periods) scaled to the run's mean speed and clipped to ``speed_range``, with stops of a
  few seconds (scenes/speed.py's traffic simulation steps a simulator per frame: hours at
  10^6 frames, so the profile here is its smooth kind plus stops, vectorised);
- **partial coverage**: each reference covers its own stretch of the route;
- **a detour** in the test: it leaves the route for a stretch (an off-route field: no
  true match) and rejoins it further on (a jump ahead).

D is small (:data:`CONFS` ``["default"]``: 32 components): it is the aligner's search that is
tested at scale, not the descriptor. Truth is exact: every frame's arc length is recorded
(NaN off the route). Same seed and config -> the same files, byte for byte; every array is
written to a temporary file (memory-mapped ``.npy`` when large) and renamed into place.

Layout of ``OUT`` (``generate(conf, out)``)::

    city.json              config, seed, runs (name, frames, coverage), what wrote it
    <run>.npy              (n, D) float32 descriptors
    <run>.positions.npy    (n,) float64 arc length in metres (NaN: off the route)

Runs: ``test`` and ``ref0`` .. ``ref{N-1}``.
"""
from __future__ import annotations

import copy
import json
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

import placematch_io

#: frames generated per block (each block has its own seeded stream: any block size of the
#: reader, the same bytes)
BLOCK = 1 << 16

CONFS: dict[str, dict[str, Any]] = {
    "default": {
        "seed": 0,
        "dim": 32,
        "test_frames": 10_000,
        "references": 4,
        # frames of each reference relative to the test's (their speeds make their coverage)
        "ref_frames_ratio": 1.0,
        "coarse_knot_m": 8.0,
        "fine_knot_m": 2.0,
        "fine_weight": 0.6,
        # the condition: x A + b + noise, A = I + change * R / sqrt(D)
        "condition_change": 0.6,
        "condition_offset": 0.8,
        "noise": 0.45,
        # metres per frame: the test's mean, each reference's mean
        "test_speed": 1.3,
        "ref_speed": 1.0,
        "speed_range": [0.4, 2.6],
        "speed_periods": [200, 3000],
        "stops_per_10k": 3.0,
        "stop_frames": [20, 120],
        # the detour: where it starts (share of the test), how long (share), how far it skips (metres)
        "detour": {"at": 0.55, "share": 0.04, "skip_m": 300.0},
        # each reference covers [start, end] of the test's route (shares of it)
        "coverage": [[0.0, 1.0], [0.0, 0.7], [0.3, 1.0], [0.1, 0.9]],
    },
}


class CityError(ValueError):
    """A bad city configuration; the message names the key and what is wrong."""


def check_conf(conf: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """``conf`` over :data:`CONFS` ``["default"]``, checked (before any work)."""
    out = copy.deepcopy(CONFS["default"])
    unknown = set(conf or {}) - set(out)
    if unknown:
        raise CityError(f"city conf: unknown key(s) {sorted(unknown)}; known: {sorted(out)}")
    for k, v in (conf or {}).items():
        out[k] = {**out[k], **v} if isinstance(out[k], dict) and isinstance(v, Mapping) else v
    for k in ("seed", "dim", "test_frames", "references"):
        v = out[k]
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < (0 if k == "seed" else 1):
            raise CityError(f"city conf {k} must be a {'non-negative' if k == 'seed' else 'positive'} integer, got {v!r}")
    if out["test_frames"] < 100:
        raise CityError(f"city conf test_frames must be >= 100, got {out['test_frames']}")
    for k in ("coarse_knot_m", "fine_knot_m", "test_speed", "ref_speed", "ref_frames_ratio"):
        if not (isinstance(out[k], (int, float)) and out[k] > 0):
            raise CityError(f"city conf {k} must be a positive number, got {out[k]!r}")
    lo, hi = out["speed_range"]
    if not 0 < lo < hi:
        raise CityError(f"city conf speed_range must be 0 < low < high, got {out['speed_range']}")
    cov = out["coverage"]
    if len(cov) < out["references"] or any(not (0 <= a < b <= 1) for a, b in cov[:out["references"]]):
        raise CityError(f"city conf coverage needs {out['references']} [start, end] shares with 0 <= start < end <= 1, "
                        f"got {cov}")
    d = out["detour"]
    if d is not None and not (0 < d["at"] < 1 and 0 <= d["share"] < 0.5 and d["skip_m"] >= 0):
        raise CityError(f"city conf detour needs 0 < at < 1, 0 <= share < 0.5, skip_m >= 0, got {d}")
    return out


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(entropy=int(seed), spawn_key=tuple(int(k) for k in key)))


class PlaceField:
    """The descriptor of every place along the route (and, with ``off_route``, of places
    off it): seeded knots, interpolated where asked."""

    def __init__(self, conf: Mapping[str, Any], length_m: float, stream: int) -> None:
        self.conf, D = conf, conf["dim"]
        self.kc, self.kf = float(conf["coarse_knot_m"]), float(conf["fine_knot_m"])
        self.coarse = _rng(conf["seed"], stream, 0).standard_normal((int(length_m / self.kc) + 3, D))
        self.fine = _rng(conf["seed"], stream, 1).standard_normal((int(length_m / self.kf) + 3, D))

    @staticmethod
    def _interp(knots: np.ndarray, u: np.ndarray) -> np.ndarray:
        i = np.clip(np.floor(u).astype(np.int64), 0, len(knots) - 2)
        w = (u - i)[:, None]
        return knots[i] * (1 - w) + knots[i + 1] * w

    def at(self, x: np.ndarray) -> np.ndarray:
        x = np.maximum(x, 0.0)
        return self._interp(self.coarse, x / self.kc) + self.conf["fine_weight"] * self._interp(self.fine, x / self.kf)


def speed_profile(conf: Mapping[str, Any], n: int, mean: float, stream: int) -> np.ndarray:
    """``(n,)`` metres per frame: a smooth seeded log-speed with stops (module docstring)."""
    rng = _rng(conf["seed"], stream, 2)
    t = np.arange(n, dtype=np.float64)
    logv = np.zeros(n)
    p0, p1 = conf["speed_periods"]
    for _ in range(4):
        period = rng.uniform(p0, p1)
        logv += rng.uniform(0.1, 0.35) * np.sin(2 * np.pi * t / period + rng.uniform(0, 2 * np.pi))
    lo, hi = conf["speed_range"]
    v = np.clip(mean * np.exp(logv - logv.mean()), lo, hi)
    stops = rng.poisson(conf["stops_per_10k"] * n / 1e4)
    a, b = conf["stop_frames"]
    for start, length in zip(rng.integers(0, n, stops), rng.integers(a, b + 1, stops)):
        v[start:start + length] = 0.0
    return v


def plan_runs(conf: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Every run's arc length per frame (NaN off the route): the exact truth."""
    m = int(conf["test_frames"])
    v = speed_profile(conf, m, conf["test_speed"], 100)
    x = np.concatenate([[0.0], np.cumsum(v[:-1])])
    d = conf["detour"]
    if d is not None:
        # share 0: a plain jump ahead of skip_m metres
        a, length = int(d["at"] * m), int(d["share"] * m)
        x[a + length:] += d["skip_m"] - (x[min(m - 1, a + length)] - x[a])  # it rejoins skip_m past where it left
        x[a:a + length] = np.nan
    runs = {"test": x}
    route = float(np.nanmax(x))
    for i in range(conf["references"]):
        s0, s1 = conf["coverage"][i]
        n = max(100, int(conf["ref_frames_ratio"] * m * (s1 - s0)))
        v = speed_profile(conf, n, conf["ref_speed"], 200 + i)
        xr = s0 * route + np.concatenate([[0.0], np.cumsum(v[:-1])]) * ((s1 - s0) * route / max(v[:-1].sum(), 1e-9))
        runs[f"ref{i}"] = xr
    return runs


def _condition(conf: Mapping[str, Any], run: int) -> tuple[np.ndarray, np.ndarray]:
    D = conf["dim"]
    rng = _rng(conf["seed"], 300 + run, 0)
    A = np.eye(D) + conf["condition_change"] * rng.standard_normal((D, D)) / np.sqrt(D)
    return A, conf["condition_offset"] * rng.standard_normal(D)


def _write_npy(path: Path, n: int, D: int, fill) -> None:
    with placematch_io.atomic_path(path) as tmp:
        arr = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float32, shape=(n, D))
        for a in range(0, n, BLOCK):
            arr[a:a + BLOCK] = fill(a, min(n, a + BLOCK))
        arr.flush()
        del arr


def generate(conf: Mapping[str, Any] | None, out: Path | str, progress: bool = False) -> Path:
    """Write the city of ``conf`` into ``out`` (layout in the module docstring) -> ``out``."""
    conf = check_conf(conf)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = plan_runs(conf)
    route = float(np.nanmax(runs["test"]))
    field = PlaceField(conf, route + 100.0, 0)
    off = PlaceField(conf, route + 100.0, 1)  # the detour's places: not on the route
    names = list(runs)
    it = names
    if progress:
        from tqdm import tqdm

        it = tqdm(names, desc="city runs", unit="run")
    meta_runs = []
    for k, name in enumerate(it):
        x = runs[name]
        A, b = _condition(conf, k)

        def fill(a: int, e: int, x=x, A=A, b=b, k=k) -> np.ndarray:
            xs = x[a:e]
            on = np.isfinite(xs)
            # the off-route places: as far along the off field as the frame is along the run
            place = np.where(on[:, None], field.at(np.where(on, xs, 0.0)), off.at(np.arange(a, e) * conf["test_speed"]))
            noise = _rng(conf["seed"], 400 + k, a // BLOCK).standard_normal((e - a, conf["dim"]))
            return (place @ A + b + conf["noise"] * noise).astype(np.float32)

        _write_npy(out / f"{name}.npy", len(x), conf["dim"], fill)
        with placematch_io.atomic_path(out / f"{name}.positions.npy") as tmp:
            np.save(tmp, x)
        meta_runs.append({"name": name, "frames": int(len(x)), "start_m": float(np.nanmin(x)), "end_m": float(np.nanmax(x)),
                          "off_route_frames": int((~np.isfinite(x)).sum())})
    placematch_io.write_json_atomic(out / "city.json", {"conf": conf, "runs": meta_runs, "route_m": route,
                                                        "writer": "scenes.city"})
    return out


def load(out: Path | str, mmap: bool = True) -> tuple[np.ndarray, list[np.ndarray], np.ndarray, list[np.ndarray]]:
    """A written city -> (test descriptors, reference descriptors, test positions, reference positions)."""
    out = Path(out)
    meta = json.loads((out / "city.json").read_text())
    names = [r["name"] for r in meta["runs"]]
    mode = "r" if mmap else None
    desc = {n: np.load(out / f"{n}.npy", mmap_mode=mode, allow_pickle=False) for n in names}
    pos = {n: np.load(out / f"{n}.positions.npy", allow_pickle=False) for n in names}
    refs = [n for n in names if n != "test"]
    return desc["test"], [desc[n] for n in refs], pos["test"], [pos[n] for n in refs]


def accuracy(best_ref: np.ndarray, best_frame: np.ndarray, matched: np.ndarray, test_pos: np.ndarray,
             ref_pos: list[np.ndarray], tolerance_m: float = 3.0) -> dict[str, float]:
    """Share of test frames right: matched to a reference frame within ``tolerance_m`` of
    the test frame's place, or (off the route, or where no reference covers it) not matched."""
    m = len(test_pos)
    err = np.full(m, np.inf)
    ok = matched & (best_ref >= 0)
    for i, rp in enumerate(ref_pos):
        sel = ok & (best_ref == i)
        err[sel] = np.abs(rp[np.clip(best_frame[sel], 0, len(rp) - 1)] - test_pos[sel])
    covered = np.isfinite(test_pos) & np.any([(test_pos >= np.nanmin(rp)) & (test_pos <= np.nanmax(rp)) for rp in ref_pos],
                                             axis=0)
    right = np.where(covered, ok & (err <= tolerance_m), ~ok)
    return {"accuracy": float(right.mean()), "matched_accuracy": float((ok & (err <= tolerance_m))[covered].mean()),
            "no_match_frames": int((~covered).sum())}


def main(conf: Mapping[str, Any] | None, out: Path | str) -> Path:
    """What a CLI calls: ``generate`` with progress."""
    return generate(conf, out, progress=True)


if __name__ == "__main__":  # pragma: no cover
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--frames", type=int, default=CONFS["default"]["test_frames"])
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    print(main({"test_frames": a.frames, "seed": a.seed}, a.out))
    os._exit(0)
