"""USD adapters (import ``pxr``): cameras, the motion manifest, stroke curves, mesh stages."""
