"""Look at a dataset: a contact sheet of the same places across all runs (the paper's
Fig. 1 idea: one column per place, one row per experience) and a plot of every run's
speed profile v(t) and position s(t).

For a generated dataset the frame shown for a run at a place is the run's frame nearest
in s, exactly the ground-truth match, so a column is the same place seen under each
condition. Any other folder of frames works too -- one folder of images, or a folder of
run folders (images directly inside or in ``<run>/frames/``, e.g. VPR-Bench's ``query/``
and ``ref/``): columns are then equal fractions of every run, and there is no speed plot
(no poses to take speeds from).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

import placematch_io

from .dataset import DATASET_FILE, Dataset, DatasetError, load_dataset

#: what counts as a frame in a plain folder
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")


def _save(fig, path: Path, dpi: int) -> Path:
    """Save a figure atomically: a temporary PNG beside ``path``, renamed into place."""
    return placematch_io.save_figure(fig, path, dpi, close=False)


def places(ds: Dataset, n: int) -> np.ndarray:
    """``n`` arc lengths spread over the stretch every run covers."""
    lo = max(float(r.s.min()) for r in ds.runs.values())
    hi = min(float(r.s.max()) for r in ds.runs.values())
    if hi <= lo:
        raise DatasetError(f"dataset {ds.root}: its runs share no stretch of route")
    margin = 0.04 * (hi - lo)
    return np.linspace(lo + margin, hi - margin, n)


def _label(name: str, run: Any, test: str) -> str:
    cond = run.meta.get("condition", {})
    what = cond.get("name", "") if isinstance(cond, dict) else str(cond)
    lat = run.meta.get("camera", {}).get("lateral_offset")
    side = "" if lat in (None, 0, 0.0) else f", {'left' if lat > 0 else 'right'} {abs(lat):.1f} m"
    return f"{name}{' (test)' if name == test else ''}\n{what}{side}"


def contact_sheet(ds: Dataset, out: Path, *, n_places: int = 6, thumb_width: float = 1.9) -> Path:
    """Draw a grid: rows = runs (test last), columns = places; write a PNG atomically."""
    check_places(n_places, "n_places")
    order = ds.references + [ds.test]
    s_places = places(ds, n_places)
    rows = []
    for name in order:
        run = ds.runs[name]
        paths = run.frame_paths()
        picks = [int(np.argmin(np.abs(run.s - s))) for s in s_places]
        rows.append((_label(name, run, ds.test), [(paths[j], j) for j in picks], name == ds.test))
    title = f"{ds.meta.get('config', {}).get('name', ds.root.name)}: the same places in every run"
    return _draw_grid(rows, [f"s = {s:.0f} m" for s in s_places], out, title, thumb_width)


def frame_runs(folder: Path) -> dict[str, list[Path]]:
    """A plain folder of frames as runs: itself if it holds images, else its run folders."""
    folder = Path(folder)

    def images(d: Path) -> list[Path]:
        d = d / "frames" if (d / "frames").is_dir() else d
        found = [p for p in d.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")]
        return sorted(found, key=lambda p: _natural(p.name))

    if not folder.is_dir():
        raise DatasetError(f"folder {folder} does not exist")
    own = images(folder)
    if own:
        return {folder.name: own}
    subs = sorted((d for d in folder.iterdir() if d.is_dir() and not d.name.startswith(".")), key=lambda d: _natural(d.name))
    runs = {d.name: images(d) for d in subs}
    runs = {k: v for k, v in runs.items() if v}
    if not runs:
        raise DatasetError(f"folder {folder} has no {DATASET_FILE} and holds no frames nor run folders of frames")
    return runs


def _natural(name: str) -> list:
    import re

    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def frames_sheet(folder: Path, out: Path, *, n_places: int = 6, thumb_width: float = 1.9) -> Path:
    """Contact sheet of a plain folder of frames: one row per run, columns at equal fractions."""
    check_places(n_places, "n_places")
    runs = frame_runs(folder)
    fractions = np.linspace(0.0, 1.0, n_places)
    rows = []
    for name, paths in runs.items():
        picks = [int(round(f * (len(paths) - 1))) for f in fractions]
        rows.append((f"{name}\n{len(paths)} frames", [(paths[j], j) for j in picks], False))
    titles = [f"{100 * f:.0f} %" for f in fractions]
    return _draw_grid(rows, titles, out, f"{Path(folder).name}: frames at equal fractions of every run (no poses)",
                      thumb_width)


def _draw_grid(rows: list[tuple[str, list[tuple[Path, int]], bool]], col_titles: list[str], out: Path, title: str,
               thumb_width: float) -> Path:
    """Thumbnails in a grid: one row per (label, [(frame file, index)], highlighted)."""
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    probe = cv2.imread(str(rows[0][1][0][0]))
    if probe is None:
        raise DatasetError(f"frame {rows[0][1][0][0]} cannot be read as an image")
    h, w = probe.shape[:2]
    thumb_h = thumb_width * h / w
    label_w = 1.7  # inches for the row labels
    n_cols = len(col_titles)
    fig_w, fig_h = thumb_width * n_cols + label_w, thumb_h * len(rows) + 0.6
    fig, axes = plt.subplots(len(rows), n_cols, figsize=(fig_w, fig_h), squeeze=False)
    for r, (label, cells, bold) in enumerate(rows):
        for c, (path, j) in enumerate(cells):
            img = cv2.imread(str(path))
            if img is None:
                plt.close(fig)
                raise DatasetError(f"frame {path} cannot be read as an image")
            ax = axes[r, c]
            ax.imshow(img[..., ::-1])
            ax.set_xticks([])
            ax.set_yticks([])
            for spine in ax.spines.values():
                spine.set_linewidth(2.5 if bold else 0.5)
            ax.text(0.02, 0.04, f"#{j}", transform=ax.transAxes, fontsize=6, color="w",
                    bbox={"facecolor": "k", "alpha": 0.4, "pad": 1, "lw": 0})
            if r == 0:
                ax.set_title(col_titles[c], fontsize=8)
            if c == 0:
                ax.set_ylabel(label, fontsize=7, rotation=0, ha="right", va="center")
    fig.suptitle(title, fontsize=9)
    fig.subplots_adjust(left=(label_w - 0.1) / fig_w, right=0.99, top=1 - 0.45 / fig_h, bottom=0.01, wspace=0.04, hspace=0.06)
    try:
        return _save(fig, out, dpi=100)
    finally:
        plt.close(fig)


def speed_plot(ds: Dataset, out: Path) -> Path:
    """Speed v(t) (from the recorded s) and position s(t) of every run; stops shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_v, ax_s) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for name in ds.meta["runs"]:
        run = ds.runs[name]
        t, s = run.column("t"), run.s
        v = np.diff(s) / np.maximum(np.diff(t), 1e-9)
        tv = t[1:]
        if len(v) > 1 and s[-1] >= float(ds.meta.get("route_length", np.inf)) - 1e-6:
            v, tv = v[:-1], tv[:-1]  # the last frame is clamped at the route's end: not a speed
        kind = run.meta.get("speed", {}).get("conf", {}).get("kind", "?")
        (line,) = ax_v.step(tv, v, where="pre", lw=1, label=f"{name} ({kind}, {len(run)} frames)")
        ax_s.plot(t, s, lw=1, color=line.get_color())
        still = np.flatnonzero(np.diff(s) == 0)
        for j in still:
            ax_s.axvspan(t[j], t[j + 1], color=line.get_color(), alpha=0.12, lw=0)
    ax_v.set_ylabel("speed [m/s]")
    ax_s.set_ylabel("arc length s [m]")
    ax_s.set_xlabel("time t [s]")
    ax_v.legend(fontsize=7)
    sync = "synchronised" if ds.meta.get("synchronised") else "desynchronised"
    ax_v.set_title(f"{ds.meta.get('config', {}).get('name', ds.root.name)}: speed profiles ({sync}; shaded: stopped)", fontsize=9)
    fig.tight_layout()
    try:
        return _save(fig, out, dpi=100)
    finally:
        plt.close(fig)


def default_speed_path(sheet: Path) -> Path:
    """``sheet.png`` -> ``sheet_speed.png`` beside it."""
    sheet = Path(sheet)
    return sheet.with_name(f"{sheet.stem}_speed.png")


#: the most columns a contact sheet has: 50 thumbnails are a 9500-pixel-wide figure already
#: (2000 took 3.9 GB and 5 minutes); more places than that cannot be told apart on a sheet
MAX_PLACES = 50


def check_places(n: object, flag: str = "--places") -> int:
    """``n`` as a number of contact-sheet columns, 1..:data:`MAX_PLACES`; else ValueError naming ``flag``."""
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_PLACES:
        raise ValueError(f"{flag} must be a number of places from 1 to {MAX_PLACES}, got {n!r}")
    return n


def main(dataset_dir: Path, out: Path, *, speed_out: Path | None = None, n_places: int = 6) -> tuple[Path, Path | None]:
    """Draw the contact sheet to ``out`` and, for a generated dataset (poses known), the
    speed plot to ``speed_out`` (default: ``<out stem>_speed.png`` beside it). Returns both
    paths; the second is ``None`` for a plain folder of frames."""
    check_places(n_places)
    out = Path(out)
    if out.suffix.lower() != ".png":
        raise ValueError(f"output {out} must be a .png file")
    if not out.parent.is_dir():
        raise OSError(f"output folder {out.parent} does not exist")
    dataset_dir = Path(dataset_dir)
    if not (dataset_dir / DATASET_FILE).is_file():
        try:
            frame_runs(dataset_dir)
        except DatasetError:
            load_dataset(dataset_dir)  # a half-generated dataset: its own message (resume hint)
            raise
        return frames_sheet(dataset_dir, out, n_places=n_places), None
    ds = load_dataset(dataset_dir)
    speed_out = Path(speed_out) if speed_out is not None else default_speed_path(out)
    return contact_sheet(ds, out, n_places=n_places), speed_plot(ds, speed_out)
