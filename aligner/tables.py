"""The Markdown tables of ``compare``: which columns a table shows and how cells print.

Rules in :data:`TABLE_COLUMNS`; re-exported by :mod:`aligner.compare`.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping, Sequence

from .compare_confs import base_method
from .metrics import METRIC_DEFINITIONS, METRIC_LABELS

if TYPE_CHECKING:
    from .compare import Run


#: (row key, header) of every column a table may show, in order. Rules (:func:`table_columns`):
#: ``name`` always; recall@K only if every row's method offers K candidates; any other column
#: whose printed value is the same in every row (of two or more) is left out and named below
#: the table.
TABLE_COLUMNS = (
    ("name", "method"), ("window", "window"),
    *((k, METRIC_LABELS[k]) for k in ("p_at_100r_paper", "auc", "r_at_100p", "p_at_100r", "recall@1", "recall@5",
                                     "recall@10")),
    ("seconds", "seconds"),
)


def definitions(keys: Sequence[str]) -> list[str]:
    """The definition lines (:data:`METRIC_DEFINITIONS`) of the metrics among ``keys``, in order, once each."""
    out: list[str] = []
    for k in keys:
        d = METRIC_DEFINITIONS.get("recall@K" if k.startswith("recall@") else k)
        if d is not None and d not in out:
            out.append(d)
    return out


def _cell(key: str, v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.2f}" if key == "seconds" else f"{v:.3f}"
    return "" if v is None else str(v)


def table_columns(rows: Sequence[Mapping[str, Any]]) -> tuple[list[tuple[str, str]], list[str]]:
    """The columns :func:`format_table` shows for ``rows``, and notes on the ones it leaves out."""
    shown, notes = [], []
    offered = min((int(r.get("candidates", 1)) for r in rows), default=1)
    hidden_k = []
    for key, head in TABLE_COLUMNS:
        if not any(key in r for r in rows):
            continue
        if key.startswith("recall@") and int(key.split("@")[1]) > offered:
            hidden_k.append(head)
            continue
        values = {_cell(key, r.get(key)) for r in rows}
        if key != "name" and len(rows) > 1 and len(values) == 1:
            notes.append(f"{head} {values.pop()}")
            continue
        shown.append((key, head))
    out = []
    if notes:
        out.append("Same for every row: " + ", ".join(notes) + ".")
    if hidden_k:
        out.append(f"{', '.join(hidden_k)} not shown: some method offers only {offered} candidate(s) per query "
                   "(candidates are more than 2 frames apart: a narrow window holds few).")
    return shown, out


def format_table(rows: Sequence[Mapping[str, Any]], title: str | None = None) -> str:
    """Rows as a Markdown table, the columns chosen by :func:`table_columns`."""
    cols, notes = table_columns(rows)
    head = "| " + " | ".join(h for _, h in cols) + " |"
    sep = "|" + "|".join("---" if k in ("name", "window") else "---:" for k, _ in cols) + "|"
    lines = [f"### {title}", ""] if title else []
    lines += [head, sep]
    for r in rows:
        lines.append("| " + " | ".join(_cell(k, r.get(k)) for k, _ in cols) + " |")
    if notes:
        lines += [""] + notes
    # the definitions one glance away: two different P@100R exist, and R@1 is easy to confuse with them
    present = [k for k, _ in TABLE_COLUMNS if any(k in r for r in rows)]
    lines += ["", "Definitions:"] + [f"- {d}" for d in definitions(present)]
    return "\n".join(lines) + "\n"


def window_label(run: Run) -> str:
    """``"±5"``, ``"whole"``, or ``"k=0"`` for the diagonal (one candidate per reference)."""
    if base_method(run.method) == "diagonal":
        return "k=0"
    if run.k_max is None and getattr(run.matches, "formulation", "velocity") in ("paper", "exact"):
        # the paper's graphs over "the whole reference" take the paper's rule: say which window
        return f"±{run.matches.k_max}"
    return "whole" if run.k_max is None else f"±{run.k_max}"


__all__ = ["TABLE_COLUMNS", "table_columns", "format_table", "window_label", "definitions"]
