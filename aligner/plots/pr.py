"""Precision-recall curves of several methods in one PNG (matplotlib, Agg backend).

``plot_pr_curves({"maxflow": curve, "seqslam": curve, ...}, "pr.png")`` draws one panel;
``plot_pr_panels({"(a) ...": {...}, "(b) ...": {...}}, "fig11.png")`` draws the paper's
Fig. 11 layout, one panel per scenario. Files are written to a temporary name and renamed.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ..atomic import save_figure  # noqa: E402
from ..metrics import PRCurve, auc  # noqa: E402
from . import TITLE_Y  # noqa: E402
from .styles import method_style  # noqa: E402

def draw_pr(ax, curves: Mapping[str, PRCurve], title: str | None = None) -> None:
    """Draw the curves into one matplotlib axes (legend shows each method's AUC)."""
    # the references of the per-reference runs, in order of appearance: one dash each
    refs = list(dict.fromkeys(n.partition("[")[2].rstrip("]") for n in curves if "[" in n))
    for name, c in curves.items():
        colour, style, width = method_style(name, refs)
        ax.plot(c.recall, c.precision, color=colour, linestyle=style, linewidth=width,
                label=f"{name} (AUC {auc(c):.2f})", drawstyle="default")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.grid(True, alpha=0.3)
    # below the axes: a dozen curves would hide each other's ends under an inset legend
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, fontsize=7, frameon=False)
    if title:
        ax.set_title(title, fontsize=9, y=TITLE_Y)


def plot_pr_curves(curves: Mapping[str, PRCurve], path: str | Path, title: str | None = None) -> Path:
    """All methods' PR curves in one panel, written to ``path`` (PNG)."""
    if not curves:
        raise ValueError("plot_pr_curves: no curves given")
    fig, ax = plt.subplots(figsize=(6, 6.5))
    draw_pr(ax, curves, title)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_pr_panels(
    panels: Mapping[str, Mapping[str, PRCurve]], path: str | Path, title: str | None = None, dpi: int = 100
) -> Path:
    """One panel per scenario (e.g. the three rotations of Fig. 11), side by side."""
    if not panels:
        raise ValueError("plot_pr_panels: no panels given")
    n = len(panels)
    fig, axes = plt.subplots(1, n, figsize=(5.0 * n, 6.6), squeeze=False)
    for ax, (name, curves) in zip(axes[0], panels.items()):
        draw_pr(ax, curves, name)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi)
