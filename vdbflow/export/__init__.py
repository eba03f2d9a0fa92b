"""Motion export: animated triangle meshes -> a sparse, dilated, fixed-transform velocity cache.

The package owns the first half of the pipeline (thesis chapter 4):

* :mod:`.velocity`  -- substep time codes, smooth (cubic Hermite) positions, central differences;
* :mod:`.motion`    -- the plain-numpy input (:class:`MeshMotion`, :func:`array_motion`, :class:`CameraPath`);
* :mod:`.voxels`    -- the sparse voxel hash table;
* :mod:`.rasterize` -- band rasterization (closest surface point, nearest wins) and interior fill;
* :mod:`.dilate`    -- the averaging halo, ``1 + ceil(max|v| dt / H)`` iterations;
* :mod:`.writer`    -- :func:`export_motion`: one ``.vdb`` per substep, manifests, resume, summary;
* :mod:`.motion2d`  -- the 2D path: motion-vector images <-> a planar velocity cache;
* :mod:`vdbflow.adapters.usd.stage` -- the USD adapter (:func:`stage_motion`, :func:`camera_path`; imports ``pxr``),
  and :mod:`vdbflow.adapters.usd.export` (:func:`export_motion` with ``write_usd``, the writer plus
  ``motion.usda``), re-exported here for the public API: this package's own modules import nothing above it.

The cache format is ``docs/cache-format.md``; read it back with
:func:`vdbflow.io.manifest.read_manifest`.
"""

from __future__ import annotations

import importlib

_LAZY = {
    "export_motion": "..adapters.usd.export",
    "ExportSummary": "writer",
    "MeshMotion": "motion",
    "PrimMotion": "motion",
    "CameraPath": "motion",
    "array_motion": "motion",
    "SampledPoints": "velocity",
    "substep_time_codes": "velocity",
    "stage_motion": "..adapters.usd.stage",
    "camera_path": "..adapters.usd.stage",
    "export_stage": "..adapters.usd.stage",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'vdbflow.export' has no attribute {name!r}")
    value = getattr(importlib.import_module(mod if mod.startswith(".") else f".{mod}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + list(_LAZY))
