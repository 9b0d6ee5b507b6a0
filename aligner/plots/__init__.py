"""Pictures people look at: one module per figure kind (matplotlib, Agg, PNG)."""
