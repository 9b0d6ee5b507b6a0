"""Matched frames side by side (the idea of the paper's Figs. 9 and 12).

One row per chosen test frame: the test frame, then its best local match in every
reference with that reference's shift ``k``; only the global best (the reference picked)
gets a border (green when it is correct, red when not, if the ground truth is given; blue
without), and the title says so.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..atomic import save_figure  # noqa: E402
from ..matches import Matches  # noqa: E402
from . import TITLE_Y  # noqa: E402


def pick_rows(num_queries: int, rows: int) -> np.ndarray:
    """Evenly spread test frames, skipping the very ends (sequence methods warm up there)."""
    if num_queries < 1 or rows < 1:
        raise ValueError(f"match sheet: need at least one test frame and one row, got {num_queries} and {rows}")
    margin = min(num_queries // 10, 10)
    return np.unique(np.linspace(margin, num_queries - 1 - margin, min(rows, num_queries)).round().astype(int))


def plot_match_sheet(
    matches: Matches,
    test_frames: np.ndarray,
    ref_frames: Sequence[np.ndarray],
    path: str | Path,
    *,
    rows: Sequence[int] | int = 6,
    names: Sequence[str] | None = None,
    correct: np.ndarray | None = None,
    title: str | None = None,
) -> Path:
    """Draw the sheet to ``path`` (PNG, written atomically).

    Args:
        matches: any matcher's result (local matches per reference, global best).
        test_frames: ``(m, H, W[, 3])`` images of the test run.
        ref_frames: one ``(m_i, H, W[, 3])`` stack per reference.
        rows: test frame indices to show, or how many to spread evenly.
        names: test name then one name per reference.
        correct: optional ``(m,)`` bool, whether each global best match is right.
    """
    N = matches.num_references
    if len(ref_frames) != N:
        raise ValueError(f"match sheet: {len(ref_frames)} reference stacks for {N} references")
    if len(test_frames) != matches.num_queries:
        raise ValueError(f"match sheet: {len(test_frames)} test frames for {matches.num_queries} queries")
    names = list(names) if names is not None else ["test"] + [f"ref {i}" for i in range(N)]
    if len(names) != N + 1:
        raise ValueError(f"match sheet: names must be the test's then {N} references', got {len(names)}")
    idx = pick_rows(matches.num_queries, rows) if isinstance(rows, (int, np.integer)) else np.asarray(rows, int)
    fig, axes = plt.subplots(len(idx), N + 1, figsize=(1.9 * (N + 1), 1.55 * len(idx) + 0.5), squeeze=False)
    cmap = "gray" if np.asarray(test_frames).ndim == 3 else None
    for r, j in enumerate(idx):
        cells = [(test_frames[j], f"{names[0]} #{j}", None)]
        for i in range(N):
            f = int(matches.local_frame[i, j])
            img = ref_frames[i][f] if 0 <= f < len(ref_frames[i]) else np.zeros_like(test_frames[j])
            label = f"{names[i + 1]} #{f} (k={f - j:+d})" if f >= 0 else f"{names[i + 1]}: none"
            best = matches.best_ref[j] == i
            colour = None
            if best:
                colour = "tab:blue" if correct is None else ("tab:green" if correct[j] else "tab:red")
            cells.append((img, label, colour))
        for c, (img, label, colour) in enumerate(cells):
            ax = axes[r, c]
            ax.imshow(img, cmap=cmap, vmin=0, vmax=255)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(label, fontsize=6.5, pad=2, y=TITLE_Y)
            for spine in ax.spines.values():
                spine.set_visible(colour is not None)
                if colour is not None:
                    spine.set_edgecolor(colour)
                    spine.set_linewidth(3)
    # the border is the one thing a reader must decode: say which frame gets one, and why
    legend = ("border: only the picked (global best) reference's frame"
              + ("" if correct is None else "; green right, red wrong"))
    fig.suptitle((title or f"{matches.method}: test frames and their best local match in every reference")
                 + "\n" + legend, fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)
