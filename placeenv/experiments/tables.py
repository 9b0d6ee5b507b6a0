"""Results as files: CSV (stable bytes), Markdown tables, JSON with config and versions, PNGs."""
from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from aligner import atomic
from aligner.atomic import write_text_atomic

def _cell(v: Any, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        if not math.isfinite(v):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        return f"{v:.{digits}f}"
    return str(v)


def rows_to_csv(rows: Sequence[Mapping[str, Any]], columns: Sequence[str] | None = None) -> str:
    """Rows as CSV text (floats with 6 decimals, so the bytes are stable)."""
    columns = list(columns or _columns(rows))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_cell(r.get(c, ""), 6) for c in columns])
    return buf.getvalue()


def _columns(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    return cols


def markdown_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str] | None = None,
                   headers: Mapping[str, str] | None = None, digits: int = 3) -> str:
    """Rows as a Markdown table (numbers right-aligned)."""
    columns = list(columns or _columns(rows))
    headers = dict(headers or {})
    def is_num(v: Any) -> bool:
        return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))

    # a column is numeric when every value it has is a number (missing cells do not count)
    numeric = {c: any(is_num(r.get(c)) for r in rows) and all(is_num(r.get(c)) or r.get(c) is None for r in rows)
               for c in columns}
    lines = ["| " + " | ".join(headers.get(c, c) for c in columns) + " |",
             "|" + "|".join("---:" if numeric[c] else "---" for c in columns) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_cell(r.get(c, ""), digits) for c in columns) + " |")
    return "\n".join(lines) + "\n"


def write_json_atomic(path: Path, data: Any) -> Path:
    """JSON (sorted keys, 2-space indent; NaN/inf as null) written atomically."""
    return atomic.write_json_atomic(path, atomic.jsonable(data))


def save_figure(fig: Any, path: Path, dpi: int = 80) -> Path:
    """Save a matplotlib figure as PNG atomically and close it."""
    # no timestamp in the PNG, so the same numbers give the same bytes
    return atomic.save_figure(fig, path, dpi, metadata={"Software": None}, bbox_inches="tight")


def versions() -> dict[str, str]:
    """Versions of what produced a result (recorded with it)."""
    import platform

    import cv2
    import networkx
    import scipy

    try:
        import maxflow

        mf = getattr(maxflow, "__version__", "?")
    except ImportError:  # pragma: no cover - a dependency
        mf = "missing"
    return {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
            "opencv": cv2.__version__, "networkx": networkx.__version__, "pymaxflow": mf}


def write_results(out_dir: Path, stem: str, rows: Sequence[Mapping[str, Any]], conf: Mapping[str, Any],
                  extra: Mapping[str, Any] | None = None) -> dict[str, Path]:
    """``<stem>.csv`` (the rows) and ``<stem>.json`` (rows + configuration + seed + versions), atomically."""
    out_dir = Path(out_dir)
    paths = {"csv": write_text_atomic(out_dir / f"{stem}.csv", rows_to_csv(rows))}
    paths["json"] = write_json_atomic(out_dir / f"{stem}.json", {
        "experiment": stem, "conf": conf, "rows": list(rows), "versions": versions(), **(extra or {})})
    return paths


# --------------------------------------------------------------------------- the report's pieces


def fig(path: str, alt: str) -> str:
    """A Markdown image of a figure under RESULTS.md's ``results/`` folder."""
    return f"![{alt}](results/{path})\n"


def fmt(v: Any, d: int = 3) -> str:
    """A number for a sentence of the report (``-`` for missing)."""
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{d}f}"
    return str(v)


def pick(rows: list[dict], **kw: Any) -> list[dict]:
    """The rows whose columns have the given values."""
    return [r for r in rows if all(r.get(k) == v for k, v in kw.items())]
