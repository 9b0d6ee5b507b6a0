"""The matching surface as a picture (the idea of the paper's Fig. 4).

One panel per reference: the cost volume ``C[i, j, k]`` as an image (test frame ``j``
across, shift ``k`` up, dark = cheap), the chosen shift ``k*`` per test frame on top,
and the frames where that reference gave the global best match marked. A last panel
shows the global score per test frame, coloured by the reference it came from.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..atomic import atomic_path
from . import TITLE_Y


def default_title(alignment: object) -> str:
    """The parameters of the run: the band's half-width for the velocity formulation (a DP
    in a band, no flow network), ``k_max`` and the flow value for the graphs."""
    N, m, K = np.shape(alignment.cost)
    if getattr(alignment, "band_centre", None) is not None:
        where = "the diagonal" if _diagonal(alignment) else "the coarse match"
        return (f"velocity alignment: N={N}, m={m}, band ±{(K - 1) // 2} frames around {where}, "
                f"eta={alignment.eta:g} (median over references)")
    flow = f", flow {alignment.flow_value:.4g}" if np.isfinite(alignment.flow_value) else ""
    return f"max-flow alignment: N={N}, m={m}, k_max={(K - 1) // 2}, eta={alignment.eta:g}, {alignment.formulation} graph{flow}"


def _diagonal(alignment: object) -> bool:
    """A banded (velocity) alignment given an integer ``k_max``: its band is the diagonal window."""
    return (getattr(alignment, "info", None) or {}).get("k_max", "auto") != "auto"


def plot_surface(alignment, path: str | Path, ref_names: Sequence[str] | None = None, title: str | None = None) -> Path:
    """Draw ``alignment``'s matching surface to the PNG ``path`` (written atomically).

    Args:
        alignment: an :class:`aligner.align.Alignment` (needs ``cost`` and ``shift``).
        path: the PNG to write.
        ref_names: one display name per reference (default ``ref 0``, ``ref 1``...).
        title: figure title (default: parameters of the run).
    """
    if getattr(alignment, "formulation", None) == "global":  # a whole matrix, not a volume of shifts
        from .global_surface import plot_global

        return plot_global(alignment, path, ref_names, title)
    cost = np.asarray(alignment.cost)
    N, m, K = cost.shape
    k_max = (K - 1) // 2
    names = list(ref_names) if ref_names is not None else [f"ref {i}" for i in range(N)]
    if len(names) != N:
        raise ValueError(f"ref_names has {len(names)} names for {N} references")
    path = Path(path)
    height = 1.9 * N + 2.5
    fig = Figure(figsize=(10, height), dpi=110)
    FigureCanvasAgg(fig)
    # Fixed margins (inches) rather than constrained layout, which took half the time
    # of drawing; the colour bars sit in inset axes so every panel keeps the same width.
    # The top margin holds the figure title (two lines at most) above the first panel's
    # own title, which sits on the panel's top edge: 0.45 in let them overlap.
    top_in = 0.85
    fig.subplots_adjust(left=0.75 / 10, right=1 - 1.0 / 10, bottom=0.5 / height, top=1 - top_in / height, hspace=0.32)
    axes = fig.subplots(N + 1, 1, sharex=True, squeeze=False)[:, 0]
    j = np.arange(m)
    # A banded alignment (formulation "velocity") stores its volume around the coarse
    # path, not around the diagonal: draw levels as offsets from that path.
    band = getattr(alignment, "band_centre", None)
    level = (np.where(alignment.local_frame >= 0, alignment.local_frame - band, 0) if band is not None
             else np.asarray(alignment.shift))
    # in the user's terms: where the match lies in the reference, in frames, relative to
    # the reference frame of the coarse pass (banded) or to the test frame's own index
    if band is not None and not _diagonal(alignment):
        ylabel = "ref. frame − coarse\nmatch (frames)"
    else:
        ylabel = "shift k = ref. frame\n− test frame"
    colours = [f"C{i % 10}" for i in range(N)]
    # Nodes outside a reference carry the worst cost (2.0): grey them out so the colour
    # scale is spent on the real costs.
    outside = cost >= 2.0
    inside_vals = cost[~outside]
    lo, hi = (np.percentile(inside_vals, [1, 99]) if inside_vals.size else (0.0, 2.0))
    cmap = matplotlib.colormaps["magma"].with_extremes(bad="0.75")
    for i, ax in enumerate(axes[:N]):
        im = ax.imshow(
            np.ma.masked_array(cost[i].T, outside[i].T), origin="lower", aspect="auto", cmap=cmap,
            vmin=float(lo), vmax=float(max(hi, lo + 1e-6)),
            extent=(-0.5, m - 0.5, -k_max - 0.5, k_max + 0.5), interpolation="nearest",
        )
        ax.step(j, level[i], where="mid", color="cyan", lw=1.2, label="k* (cut surface)" if band is None else "match")
        best = alignment.best_ref == i
        ax.plot(j[best], level[i][best], "o", ms=2.5, color="lime", label="global best from here")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{names[i]}: matching surface over the cost volume", fontsize=9, loc="left", y=TITLE_Y)
        fig.colorbar(im, cax=ax.inset_axes([1.01, 0.0, 0.012, 1.0]), label="cost (grey: outside)")
    axes[0].legend(loc="upper right", fontsize=7, framealpha=0.7)
    ax = axes[-1]
    score = np.asarray(alignment.score, dtype=float)
    for i in range(N):
        sel = (alignment.best_ref == i) & np.isfinite(score)
        ax.plot(j[sel], score[sel], ".", ms=3, color=colours[i], label=names[i])
    ax.set_ylabel("best cost")
    ax.set_xlabel("test frame j")
    ax.set_title("global best match per test frame (score of eq. 8), by reference", fontsize=9, loc="left", y=TITLE_Y)
    if N > 1:
        ax.legend(loc="upper right", fontsize=7, ncol=min(N, 4))
    # anchored in inches from the top, so its distance to the first panel is the same for any N
    fig.suptitle(title or default_title(alignment), fontsize=10, y=1 - 0.12 / height, va="top", wrap=True)
    with atomic_path(path, ".tmp") as tmp:
        fig.savefig(tmp, format="png")
    return path
