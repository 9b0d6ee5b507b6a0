"""Pictures people look at: one module per figure kind (matplotlib, Agg, PNG)."""

#: panel titles at a fixed height (axes fraction) instead of matplotlib's automatic one,
#: which measures every axis's ticks to clear them (45 % of the surface figure's drawing,
#: ~0.45 s of ~1 s here); no panel here has ticks above it, so the pixels are the same
TITLE_Y = 1.0
