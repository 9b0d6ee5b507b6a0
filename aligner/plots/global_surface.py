"""The default's picture: every reference's whole cost matrix with the path through it.

One panel per reference: the sequence costs (test frame across, reference frame up, dark =
cheap, in z units of the frame's background), the optimum path where it runs in this
reference, and the frames it leaves hidden ("no match") marked along the bottom. A last
panel shows each frame's score (the margin to the best path that does not match it; lower
is more certain), coloured by the reference picked, hidden frames in grey.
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

#: matrices larger than this on a side are shown block-averaged (the PNG has fewer pixels)
MAX_SIDE = 1200


def _shrink(c: np.ndarray) -> tuple[np.ndarray, int, int]:
    fm = max(1, -(-c.shape[0] // MAX_SIDE))
    fn = max(1, -(-c.shape[1] // MAX_SIDE))
    if fm == 1 and fn == 1:
        return c.astype(np.float32), 1, 1
    m, n = (c.shape[0] // fm) * fm, (c.shape[1] // fn) * fn
    return c[:m, :n].reshape(m // fm, fm, n // fn, fn).min(axis=(1, 3)).astype(np.float32), fm, fn


def plot_global(alignment, path: str | Path, ref_names: Sequence[str] | None = None, title: str | None = None) -> Path:
    """Draw a ``formulation="global"`` alignment to the PNG ``path`` (written atomically)."""
    from ..sequence_costs import SCALE

    lengths = tuple(alignment.ref_lengths)
    N = len(lengths)
    names = list(ref_names) if ref_names is not None else [f"ref {i}" for i in range(N)]
    if len(names) != N:
        raise ValueError(f"ref_names has {len(names)} names for {N} references")
    cost = np.asarray(alignment.cost)[0]
    m = cost.shape[0]
    offsets = np.cumsum((0,) + lengths)
    path = Path(path)
    height = 2.4 * N + 2.2
    fig = Figure(figsize=(10, height), dpi=110)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=0.75 / 10, right=1 - 1.0 / 10, bottom=0.5 / height, top=1 - 0.55 / height, hspace=0.35)
    axes = fig.subplots(N + 1, 1, sharex=True, squeeze=False)[:, 0]
    j = np.arange(m)
    cmap = matplotlib.colormaps["magma"]
    path_ref = getattr(alignment, "path_ref", alignment.best_ref)
    path_frame = getattr(alignment, "path_frame", alignment.best_frame)
    matched = np.asarray(getattr(alignment, "matched", np.ones(m, bool)))
    for i, ax in enumerate(axes[:N]):
        c = cost[:, offsets[i]:offsets[i + 1]] / SCALE
        small, fm, fn = _shrink(c)
        lo, hi = np.percentile(small, [1, 99])
        im = ax.imshow(small.T, origin="lower", aspect="auto", cmap=cmap, vmin=float(lo), vmax=float(max(hi, lo + 1e-6)),
                       extent=(-0.5, m - 0.5, -0.5, lengths[i] - 0.5), interpolation="nearest")
        here = path_ref == i
        ax.plot(j[here], path_frame[here], ".", ms=1.5, color="cyan", label="path (matched here)")
        hid = ~matched
        if hid.any():
            ax.plot(j[hid], np.zeros(int(hid.sum())), "|", ms=6, color="0.8", label="no match (hidden)")
        ax.set_ylabel(f"{names[i]} frame")
        ax.set_title(f"{names[i]}: sequence cost of each (test, reference) frame pair, z units", fontsize=9, loc="left",
                     y=TITLE_Y)
        fig.colorbar(im, cax=ax.inset_axes([1.01, 0.0, 0.012, 1.0]), label="cost (z)")
        ax.legend(loc="upper left", fontsize=7, framealpha=0.7, markerscale=4)
    ax = axes[-1]
    score = np.asarray(alignment.score, dtype=float)
    for i in range(N):
        sel = (alignment.best_ref == i) & matched
        ax.plot(j[sel], score[sel], ".", ms=3, color=f"C{i % 10}", label=names[i])
    if (~matched).any():
        ax.plot(j[~matched], score[~matched], ".", ms=3, color="0.6", label="no match")
    ax.axhline(0, color="0.3", lw=0.6)
    ax.set_ylabel("score (z, lower = surer)")
    ax.set_xlabel("test frame")
    ax.set_title("per test frame: the optimum minus the best path that does not match it here", fontsize=9,
                 loc="left", y=TITLE_Y)
    ax.legend(loc="upper right", fontsize=7, ncol=min(N + 1, 5))
    fig.text(0.5, 1 - 0.2 / height, title or (
        f"global alignment: {m} test frames, {N} reference(s), {int(matched.sum())} matched, "
        f"{int((~matched).sum())} no match, {alignment.info.get('jumps', 0)} jumps"), ha="center", va="top", fontsize=10)
    with atomic_path(path, ".tmp") as tmp:
        fig.savefig(tmp, format="png")
    return path
