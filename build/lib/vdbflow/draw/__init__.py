"""Strokes to pictures: depth lifting, the display list and raster, SVG, previews.

Builds on :mod:`vdbflow.io` and :mod:`vdbflow.core`.
"""
