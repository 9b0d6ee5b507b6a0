"""True positives, false positives and false negatives along the route (the paper's Fig. 8)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..atomic import save_figure  # noqa: E402
from . import TITLE_Y  # noqa: E402


def outcome_masks(accepted: np.ndarray, correct: np.ndarray, has_true: np.ndarray) -> dict[str, np.ndarray]:
    """TP: accepted and right; FP: accepted and wrong; FN: rejected though a true match exists."""
    accepted, correct, has_true = (np.asarray(a, bool) for a in (accepted, correct, has_true))
    if not (accepted.shape == correct.shape == has_true.shape):
        raise ValueError(
            f"route map: accepted {accepted.shape}, correct {correct.shape} and has_true {has_true.shape} differ"
        )
    return {"TP": accepted & correct, "FP": accepted & ~correct, "FN": ~accepted & has_true}


def plot_route_map(
    xy: np.ndarray,
    accepted: np.ndarray,
    correct: np.ndarray,
    has_true: np.ndarray,
    path: str | Path,
    *,
    route_xy: np.ndarray | None = None,
    title: str | None = None,
) -> Path:
    """Draw the test run's positions coloured by outcome to ``path`` (PNG, atomic).

    Args:
        xy: ``(m, 2)`` test frame positions (metres).
        accepted: ``(m,)`` bool, the match passed the threshold.
        correct: ``(m,)`` bool, the global best match is within the tolerance.
        has_true: ``(m,)`` bool, a true match exists.
        route_xy: optional dense polyline of the whole route, drawn underneath.
    """
    xy = np.asarray(xy, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) != len(accepted):
        raise ValueError(f"route map: xy must be ({len(accepted)}, 2), got {xy.shape}")
    masks = outcome_masks(accepted, correct, has_true)
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    line = route_xy if route_xy is not None else xy
    ax.plot(line[:, 0], line[:, 1], "-", color="0.8", lw=3, zorder=0, label="route")
    style = {"TP": ("o", "none", "k", 22), "FP": ("x", "tab:red", "tab:red", 26), "FN": (".", "tab:blue", "tab:blue", 14)}
    for name, (marker, face, edge, size) in style.items():
        pts = xy[masks[name]]
        kw = {"facecolors": face, "edgecolors": edge} if marker == "o" else {"c": face}
        ax.scatter(pts[:, 0], pts[:, 1], marker=marker, s=size, linewidths=1, label=f"{name} ({len(pts)})", **kw)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or "localisation along the route", fontsize=9, y=TITLE_Y)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)
