"""Motion export (placeholder docstring, replaced below)."""
