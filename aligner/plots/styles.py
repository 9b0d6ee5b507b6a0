"""One colour and line style per method, the same in every figure (PR curves of ``compare``,
``align``, ``run-agent``, the demo, the experiments).

:data:`METHOD_STYLES` is the fixed table, keyed by the name a method has in a table or a
legend: every method of ``compare`` and its labelled rows, the demo's extra max-flow rows
and the env's agents. Each entry differs from every other in colour or in line style, so
two curves never look alike. A name the table does not hold gets a style derived from it
alone (:func:`method_style`): a variant ``method:options`` the method's colour with a dash
of its own (never solid: solid is the method itself), a per-reference run
``method[reference]`` the method's colour with a dotted-family dash, by the reference's
place in the figure (see :func:`method_style`). Derived from the name with crc32 (``hash()`` of a str changes between processes; figures must not).
"""
from __future__ import annotations

import zlib
from typing import NamedTuple, Sequence


class Style(NamedTuple):
    colour: str
    linestyle: object
    linewidth: float


_SOLID, _DASHED, _DASHDOT, _DOTTED = "-", "--", "-.", ":"

#: name -> style; compare's methods (:data:`aligner.compare_confs.METHODS`), their labelled
#: rows, the demo's rows and the agents (:data:`placeenv.agents.AGENTS`)
METHOD_STYLES: dict[str, Style] = {
    "maxflow": Style("tab:red", _SOLID, 1.8),
    "maxflow:paper": Style("tab:orange", _DASHED, 1.4),
    "maxflow:exact": Style("tab:brown", _DASHDOT, 1.4),
    "maxflow:exact,uncoupled": Style("tab:brown", (0, (5, 1, 1, 1, 1, 1)), 1.4),
    "seqslam": Style("tab:blue", _SOLID, 1.6),
    "seqslam:whole": Style("tab:blue", _DASHED, 1.2),
    "ablem": Style("tab:green", _SOLID, 1.6),
    "ablem:whole": Style("tab:green", _DASHED, 1.2),
    "nearest": Style("tab:purple", _SOLID, 1.6),
    "nearest:whole": Style("tab:purple", _DASHED, 1.2),
    "dag": Style("tab:olive", _SOLID, 1.6),
    "random": Style("tab:gray", _DOTTED, 1.4),
    "random:whole": Style("tab:gray", _DASHDOT, 1.2),
    "diagonal": Style("black", (0, (4, 1, 1, 1)), 1.2),
    # the env's agents that are not compare methods
    "oracle": Style("gold", _SOLID, 1.6),
    "ppo": Style("tab:pink", _SOLID, 1.6),
    "global": Style("darkcyan", _SOLID, 1.6),
}

#: dashes for names the table does not hold (none solid: solid is the method's own row)
_VARIANT_DASHES = ((0, (5, 2)), (0, (3, 1, 1, 1, 1, 1)), (0, (8, 2, 2, 2)), (0, (2, 2)), (0, (6, 1, 1, 1)))
_REFERENCE_DASHES = ((0, (1, 1)), (0, (1, 2.5)), (0, (3, 1, 1, 1)), (0, (1, 1, 1, 3)), (0, (0.5, 1.5)))


def method_style(name: str, references: Sequence[str] = ()) -> Style:
    """The style of the method (or table row) called ``name``; see the module docstring.

    ``references``: the reference names of the figure, in order; a per-reference run of
    the k-th takes the k-th dotted dash (distinct within a figure, and the same in every
    figure of those references), else one derived from the reference's name.
    """
    if name in METHOD_STYLES:
        return METHOD_STYLES[name]
    head, bracket, ref = name.partition("[")
    if bracket:  # a method run on one reference alone: its method's colour, a dotted-family dash
        base = method_style(head)
        ref = ref.rstrip("]")
        k = list(references).index(ref) if ref in references else zlib.crc32(ref.encode())
        return Style(base.colour, _REFERENCE_DASHES[k % len(_REFERENCE_DASHES)], 1.1)
    method, colon, _ = head.partition(":")
    if colon and method in METHOD_STYLES:
        dash = _VARIANT_DASHES[zlib.crc32(head.encode()) % len(_VARIANT_DASHES)]
        return Style(METHOD_STYLES[method].colour, dash, 1.1)
    # a method nobody listed: a colour of its own from the name (still stable across runs)
    palette = ("tab:cyan", "darkgoldenrod", "teal", "slateblue", "crimson", "darkkhaki")
    return Style(palette[zlib.crc32(name.encode()) % len(palette)], _SOLID, 1.4)


__all__ = ["METHOD_STYLES", "Style", "method_style"]
