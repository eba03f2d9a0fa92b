"""The bottom layer: errors, the memory cap, value types (Transform, SparseGrid, strokes, cameras).

Imports nothing from the rest of vdbflow and no optional heavy library.
"""
